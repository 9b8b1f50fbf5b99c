"""The `ssrloc` command line (the top layer: it imports the experiments, nothing imports it)."""

import os

# OpenMP threads that spin while they wait collapse on a busy machine: LLMZip at 2 torch threads fell from
# ~145 to 36 tokens/s encode and 8.5 decode with one competing process (benchmarks/bench_llmzip.py). Passive
# waiting keeps it at ~83. Read once, when torch loads its OpenMP runtime, so it is set before any import.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
# rerun's Rust side logs its own errors to stderr; the CLI reports them as one line (RerunLogger.close)
os.environ.setdefault("RUST_LOG", "off")
os.environ.setdefault("TORCH_CPP_LOG_LEVEL", "ERROR")  # torch.distributed's C++ warnings: the CLI says it in one line

from .main import build_parser, main  # noqa: E402

__all__ = ["build_parser", "main"]
