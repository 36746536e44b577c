"""Derives `azureloong.xml` (this folder) from the upstream AzureLoong MJCF; run once, by hand.

  python envs/assets/azureloong/derive_mjcf.py --source PATH/TO/AzureLoong.xml

What it changes and why is listed in CHANGES.md: meshes are replaced by primitive visual geoms (the
STL files are not redistributed), only the feet collide (4 sole spheres each, with the floor,
through explicit pairs), the options are tuned for MJX, and the leg motors become direct-torque motors with the
effort limits of the upstream gear x ctrl ranges. Body tree, joint axes, ranges and inertials are
copied unchanged.
"""

from __future__ import annotations

import argparse
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np

_SOLE_R = 0.01  # radius of the sole contact spheres (m)
LEG_JOINTS = tuple(f"J_{part}_{side}_{dof}" for side in ("l", "r") for part, dof in (
    ("hip", "roll"), ("hip", "yaw"), ("hip", "pitch"), ("knee", "pitch"), ("ankle", "pitch"), ("ankle", "roll")))

# Visual capsule radius by link-name fragment (metres); the first match wins.
_RADIUS = (("arm", 0.04), ("hip_l_pitch", 0.065), ("hip_r_pitch", 0.065), ("knee", 0.05), ("hip", 0.055),
           ("waist", 0.06), ("head", 0.03))

_HEADER = """<!--
  AzureLoong (OpenLoong "Qinglong") full-size humanoid, MJX-friendly derivative.
  Copyright (C) 2024 Humanoid Robot (Shanghai) Co., Ltd. Licensed under the Apache License 2.0 (LICENSE).
  Derived from loongOpen/openloong-dyn-control models/AzureLoong.xml (commit 9f772a1) by
  derive_mjcf.py; modified: primitive geoms instead of meshes, feet-floor contact pairs only, MJX
  options, leg torque motors, reflected armature. See CHANGES.md.
-->
"""


def _floats(s: str) -> np.ndarray:
  return np.array([float(x) for x in s.split()])


def _fmt(v) -> str:
  return " ".join(f"{x:.6g}" for x in np.atleast_1d(v))


def _radius(name: str) -> float:
  for frag, r in _RADIUS:
    if frag in name:
      return r
  return 0.04


def _visual(parent: ET.Element, **attrs) -> None:
  attrs.setdefault("class", "visual")
  ET.SubElement(parent, "geom", {k: str(v) for k, v in attrs.items()})


def _decorate(body: ET.Element) -> None:
  """Replaces a body's mesh geoms by primitives: a capsule to each child, special shapes for leaves."""
  name = body.get("name")
  for g in list(body.findall("geom")):
    if g.get("type") == "mesh":
      body.remove(g)
  children = body.findall("body")
  for child in children:
    p = _floats(child.get("pos", "0 0 0"))
    if np.linalg.norm(p) > 0.03 and name != "base_link" and not name.startswith("Link_waist"):
      _visual(body, type="capsule", fromto=_fmt(np.concatenate([np.zeros(3), p])), size=f"{_radius(name):g}")
  if name == "base_link":  # chest and shoulders
    _visual(body, type="box", pos="-0.01 0 0.25", size="0.09 0.13 0.16", material="body")
    _visual(body, type="capsule", fromto="0 -0.16 0.39 0 0.16 0.39", size="0.05", material="body")
  elif name == "Link_head_pitch":
    _visual(body, type="sphere", pos="0.02 0.0346 0.12", size="0.095", material="head")
  elif name.startswith("Link_arm_") and name.endswith("_07"):
    ipos = _floats(body.find("inertial").get("pos"))
    _visual(body, type="capsule", fromto=_fmt(np.concatenate([np.zeros(3), 2 * ipos])), size="0.035")
  elif name == "Link_waist_yaw":  # pelvis
    ipos = _floats(body.find("inertial").get("pos"))
    _visual(body, type="box", pos=_fmt(ipos), size="0.08 0.15 0.07", material="body")
  elif name == "Link_waist_roll":
    _visual(body, type="capsule", fromto="0 0 0.05 0 0 -0.06", size="0.07", material="body")


def derive(source: Path) -> str:
  root = ET.parse(source).getroot()
  root.set("model", "azureloong")
  root.find("compiler").attrib = {"angle": "radian", "autolimits": "true"}
  for tag in ("size", "asset", "sensor", "actuator", "contact", "default"):
    for el in root.findall(tag):
      root.remove(el)
  opt = root.find("option")
  opt.attrib = {"timestep": "0.004", "iterations": "4", "ls_iterations": "6", "solver": "Newton",
                "cone": "pyramidal", "jacobian": "dense", "gravity": "0 0 -9.81"}
  for el in list(opt):
    opt.remove(el)
  ET.SubElement(opt, "flag", {"eulerdamp": "disable"})

  default = ET.Element("default")
  ET.SubElement(default, "joint", {"damping": "0.1", "frictionloss": "2", "armature": "0.01"})
  ET.SubElement(default, "geom", {"contype": "0", "conaffinity": "0", "density": "0"})
  vis = ET.SubElement(default, "default", {"class": "visual"})
  ET.SubElement(vis, "geom", {"group": "1", "material": "limb"})
  foot = ET.SubElement(default, "default", {"class": "foot"})
  ET.SubElement(foot, "geom", {"type": "box", "group": "1", "material": "foot"})  # visual; the sole spheres collide
  asset = ET.Element("asset")
  ET.SubElement(asset, "texture", {"name": "grid", "type": "2d", "builtin": "checker", "rgb1": "0.22 0.25 0.3",
                                   "rgb2": "0.32 0.35 0.4", "width": "512", "height": "512"})
  ET.SubElement(asset, "texture", {"name": "sky", "type": "skybox", "builtin": "gradient", "rgb1": "0.55 0.7 0.85",
                                   "rgb2": "0.1 0.12 0.15", "width": "256", "height": "256"})
  ET.SubElement(asset, "material", {"name": "grid", "texture": "grid", "texrepeat": "1 1", "texuniform": "true", "reflectance": "0.1"})
  ET.SubElement(asset, "material", {"name": "body", "rgba": "0.85 0.86 0.88 1"})
  ET.SubElement(asset, "material", {"name": "limb", "rgba": "0.25 0.45 0.8 1"})
  ET.SubElement(asset, "material", {"name": "head", "rgba": "0.15 0.15 0.18 1"})
  ET.SubElement(asset, "material", {"name": "foot", "rgba": "0.9 0.35 0.2 1"})
  ET.SubElement(root, "visual").append(ET.Element("headlight", {"diffuse": "0.6 0.6 0.6", "ambient": "0.3 0.3 0.3"}))
  for i, el in enumerate((default, asset)):
    root.insert(2 + i, el)

  # Upstream gears: leg armature (rotor inertia) is reflected through gear^2; torque limit = gear x ctrl.
  src_root = ET.parse(source).getroot()
  gear, limit = {}, {}
  for m in src_root.find("actuator").findall("motor"):
    gear[m.get("joint")] = float(m.get("gear"))
    limit[m.get("joint")] = float(m.get("gear")) * _floats(m.get("ctrlrange"))[1]

  world = root.find("worldbody")
  world.insert(0, ET.Element("geom", {"name": "floor", "type": "plane", "size": "0 0 0.05", "material": "grid", "group": "0"}))
  ET.SubElement(world, "light", {"name": "sun", "pos": "0 0 4", "dir": "0 0 -1", "directional": "true"})
  base = world.find("body")
  base.set("pos", "0 0 1.1")
  base.find("freejoint").set("name", "float_base")
  ET.SubElement(base, "camera", {"name": "track", "mode": "trackcom", "pos": "2.3 -2.3 -0.25", "xyaxes": "0.707 0.707 0 -0.03 0.03 1"})
  for body in base.iter("body"):
    _decorate(body)
    j = body.find("joint")
    if j is not None and j.get("name") in LEG_JOINTS:
      j.set("armature", f"{float(j.get('armature')) * gear[j.get('name')] ** 2:.5g}")
    for g in body.findall("geom"):
      if g.get("type") == "box" and g.get("class") is None:  # the upstream foot collision box
        side = "l" if "_l_" in body.get("name") else "r"
        g.attrib = {"name": f"{side}_foot", "class": "foot", "pos": g.get("pos"), "size": g.get("size")}
        # Collide through 4 spheres in the sole's corners instead of the box: MJX's plane-box collider
        # keeps only the corners within 1 mm of the deepest one, so a slightly tilted box foot rocks on
        # an edge in MJX but not in MuJoCo C; sphere-plane contacts are the same in both.
        pos, size = _floats(g.get("pos")), _floats(g.get("size"))
        for k, (sx, sy) in enumerate(((1, 1), (1, -1), (-1, 1), (-1, -1))):
          c = pos + np.array([sx * (size[0] - _SOLE_R), sy * (size[1] - _SOLE_R), -size[2] + _SOLE_R])
          ET.SubElement(body, "geom", {"name": f"{side}_sole{k}", "type": "sphere", "size": f"{_SOLE_R:g}",
                                       "pos": _fmt(c), "group": "3", "rgba": "0.2 0.2 0.2 1"})
    for s in body.findall("site"):
      if s.get("name") != "imu":
        body.remove(s)

  contact = ET.SubElement(root, "contact")
  for side in ("l", "r"):
    for k in range(4):
      ET.SubElement(contact, "pair", {"name": f"floor_{side}_sole{k}", "geom1": "floor", "geom2": f"{side}_sole{k}",
                                      "condim": "3", "friction": "1 1 0.005 0.0001 0.0001"})
  act = ET.SubElement(root, "actuator")
  for jn in LEG_JOINTS:
    ET.SubElement(act, "motor", {"name": jn.replace("J_", "M_"), "joint": jn, "gear": "1",
                                 "ctrlrange": f"{-limit[jn]:.4g} {limit[jn]:.4g}"})
  ET.indent(root, "  ")
  return _HEADER + ET.tostring(root, encoding="unicode") + "\n"


def main() -> None:
  parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  parser.add_argument("--source", type=Path, required=True, help="upstream AzureLoong.xml")
  parser.add_argument("--out", type=Path, default=Path(__file__).with_name("azureloong.xml"))
  args = parser.parse_args()
  args.out.write_text(derive(args.source))
  print(f"wrote {args.out}")


if __name__ == "__main__":
  main()
