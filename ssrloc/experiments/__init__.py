"""Experiments: the library functions behind the commands. They combine the stages (scene -> map ->
container -> localization) and return dataclass summaries; they never print."""

from . import hyperprior as _hyperprior  # noqa: E402,F401  (registers the learned image codec's training images)
