"""The one thing pyproject.toml cannot say: the plant library's folders, each a package of
nesc_cosim.plants (fmus/<Plant> -> nesc_cosim.plants.<Plant>). Listed here from the folder
itself, so that a new plant needs no edit; setuptools otherwise warned once per plant folder
("Package would be ignored", 14 blocks, 560 of an install's 788 log lines)."""

from pathlib import Path

from setuptools import setup

ROOT = Path(__file__).resolve().parent
plants = sorted(p.name for p in (ROOT / "fmus").iterdir() if p.is_dir() and not p.name.startswith((".", "_")))
setup(packages=["nesc_cosim", "nesc_cosim.plants"] + [f"nesc_cosim.plants.{name}" for name in plants])
