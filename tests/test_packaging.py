"""The distribution ships its licences: the project's own and that of every bundled third-party asset."""

from __future__ import annotations

import importlib.metadata
import tomllib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PROJECT = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]


def _licence_files() -> set[str]:
  return {
    p.relative_to(ROOT).as_posix() for glob in PROJECT["license-files"] for p in ROOT.glob(glob)
  }


def test_every_licence_glob_matches_and_every_asset_folder_has_its_licence():
  for glob in PROJECT["license-files"]:
    assert list(ROOT.glob(glob)), f"license-files entry {glob!r} matches no file"
  files = _licence_files()
  assert "LICENSE" in files
  for folder in sorted(p for p in (ROOT / "envs" / "assets").iterdir() if p.is_dir()):
    assert f"envs/assets/{folder.name}/LICENSE" in files, f"{folder} ships without its LICENSE"


def test_installed_metadata_declares_the_licences():
  """The installed build (what `pip install` made of pyproject.toml) carries the same licence
  expression and files: a build backend that ignored them would ship the assets unlicensed."""
  try:
    meta = importlib.metadata.metadata("c2net-jax")
  except importlib.metadata.PackageNotFoundError:
    pytest.skip("c2net-jax is not installed (run from a checkout on PYTHONPATH)")
  assert meta["License-Expression"] == PROJECT["license"]
  assert set(meta.get_all("License-File") or []) == _licence_files()
