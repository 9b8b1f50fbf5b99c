"""Scenes: procedural Replica-/KITTI-style sequences, the CPU renderer and the dataset layouts."""

from .dataset import Dataset, load_dataset, write_scene
from .generate import SCENE_KINDS, Scene, SceneConfig, make_scene

__all__ = ["Dataset", "load_dataset", "write_scene", "SCENE_KINDS", "Scene", "SceneConfig", "make_scene"]
