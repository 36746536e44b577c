"""Golden files: the markdown summaries, the tables and the report page rendered from stored results
are byte for byte what was recorded (tests/data/hopper-ppo-sb3/README.md, tests/data/tables/README.md).

Only rendering is compared: every number comes from a stored JSON or NumPy file and is formatted,
none is computed through XLA, so the bytes do not depend on the machine."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

from c2net_jax import storage
from c2net_jax.report import markdown
from c2net_jax.report.html import page, tables

REPO = Path(__file__).resolve().parents[1]
RUN = Path("tests") / "data" / "hopper-ppo-sb3"  # relative: the page names the run as given
TABLES = REPO / "tests" / "data" / "tables"
ASSETS = REPO / "c2net_jax" / "report" / "html" / "templates"


@pytest.fixture
def experiments(monkeypatch):
  monkeypatch.syspath_prepend(str(REPO / "experiments"))


def test_pipeline_summary_md_from_summary_json():
  summary = storage.read_json(REPO / RUN / "summary.json")
  assert markdown.pipeline_summary_markdown(summary) == (REPO / RUN / "summary.md").read_text()


def test_sweep_summary_with_controls():
  result = storage.read_json(REPO / RUN / "controls" / "sweep.json")
  text = markdown.sweep_markdown("C2-Net sweep on hopper", result)
  assert text == (REPO / RUN / "controls" / "summary.md").read_text()


def test_snapshot_sweep_summary_with_controls():
  result = storage.read_json(TABLES / "snapshots_sweep.json")
  text = markdown.snapshot_sweep_markdown("C2-Net sweep over snapshots of hopper", result)
  assert text == (TABLES / "snapshots_summary.md").read_text()


def with_assets(text):
  """The golden page with its inlined style and script put back: the stored page holds the marker
  `/* c2net: NAME */` (exactly once) where the page inlines templates/NAME, so those files are not
  stored twice."""
  for name in ("page.css", "graph.js"):
    marker = f"/* c2net: {name} */"
    assert text.count(marker) == 1, marker
    text = text.replace(marker, (ASSETS / name).read_text())
  return text


def test_report_page(monkeypatch):
  """The whole page, byte for byte, against report.html with its style and script spliced back in."""
  monkeypatch.chdir(REPO)
  expected = with_assets((RUN / "report.html").read_text())
  assert page.build([RUN], RUN / "report.html") == expected


def test_comparison_table(monkeypatch):
  monkeypatch.chdir(REPO)
  sections = [page.run_section(RUN, RUN, page.ReportConfig(), k) for k in range(2)]
  assert tables.comparison_table(sections) + "\n" == (TABLES / "comparison.html").read_text()


def test_paper_table(experiments):
  import paper_table

  rows = storage.read_json(TABLES / "paper_table.json")["rows"]
  assert paper_table.markdown(rows) == (TABLES / "paper_table.md").read_text()


@pytest.mark.parametrize("name", ["hopper-ppo-smoke", "hopper-sac-sb3", "walker2d-ppo-sb3"])
def test_seed_table(experiments, name):
  import seed_replication as sr

  t = storage.read_json(TABLES / "seeds" / name / "seeds.json")
  env, algo = name.split("-")[:2]
  text = sr.markdown(
    env,
    algo,
    sr.label(t["settings"]),
    t["rows"],
    t["summary"],
    t["command"],
    t.get("policies") is not None,
    t.get("stopped", []),
  )
  assert text == (TABLES / "seeds" / name / "README.md").read_text()


def test_seed_index(experiments, tmp_path):
  import seed_replication as sr

  for d in (TABLES / "seeds").iterdir():
    if d.is_dir():
      shutil.copytree(d, tmp_path / d.name)
  sr.write_index(tmp_path)
  assert (tmp_path / "README.md").read_text() == (TABLES / "seeds" / "README.md").read_text()


def test_fixture_is_self_contained():
  """The frozen run names its policy inside tests/data: nothing of it is read from experiments/."""
  from c2net_jax.run_dir import RunDir

  run = RunDir(REPO / RUN)
  assert run.policy().resolve() == (REPO / RUN / "policy").resolve()
  assert run.ncm().is_dir() and run.state_model().is_file()
