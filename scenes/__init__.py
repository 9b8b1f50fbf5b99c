"""Scenes: procedural Replica-/KITTI-style sequences, the CPU renderer and the dataset layouts."""

from .dataset import Dataset, load_dataset, read_scene_truth, write_scene
from .generate import Scene, SceneConfig, make_scene

__all__ = ["Dataset", "load_dataset", "read_scene_truth", "write_scene", "Scene", "SceneConfig", "make_scene"]
