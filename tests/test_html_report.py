"""`c2net report` on a copy of the frozen hopper run (tests/data/hopper-ppo-sb3), opened in headless
Chromium: the page holds the summary table with the run's numbers and CIs, the run's figure, the
causal subgraph as inline SVG (one titled element per edge), the explanation and a playable video;
it raised no JavaScript error and loads nothing from the network. Several runs side by side, linked videos and
the pipeline's own report.html are checked without a browser."""

from __future__ import annotations

import html.parser
import re
import shutil
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest

from c2net_jax import storage
from c2net_jax.report import explain
from c2net_jax.report.html import page as html_page
from c2net_jax.report.html.format import markdown_html, wilson_ci
from c2net_jax.report.video import writers

pytestmark = pytest.mark.mjx  # MJX programs: XLA's optimisations on (see conftest)
REPO = Path(__file__).resolve().parents[1]
RUN = REPO / "tests" / "data" / "hopper-ppo-sb3"  # a frozen run (its README.md)
CHROMIUM = next(
  (p for p in map(shutil.which, ("chromium", "chromium-browser", "google-chrome")) if p), None
)

# Injected into a copy of the page before anything else runs: uncaught errors, rejected promises,
# console.error calls and failed resources are written into <pre id="js-errors">; a media element
# that decoded its first frame gets data-loaded="WxH duration".
PROBE = """<script>
(function () {
  var errs = [];
  function put(m) { errs.push(String(m)); var el = document.getElementById('js-errors');
    if (el) el.textContent = errs.join('\\n'); }
  window.addEventListener('error', function (e) {
    if (e.target && e.target !== window && e.target.tagName) put('resource error: ' + e.target.tagName);
    else put('error: ' + e.message);
  }, true);
  window.addEventListener('unhandledrejection', function (e) { put('rejection: ' + e.reason); });
  var ce = console.error;
  console.error = function () { put('console.error: ' + Array.prototype.join.call(arguments, ' '));
    ce.apply(console, arguments); };
  document.addEventListener('loadeddata', function (e) {
    e.target.setAttribute('data-loaded', e.target.videoWidth + 'x' + e.target.videoHeight + ' ' +
      e.target.duration);
  }, true);
  document.addEventListener('DOMContentLoaded', function () {
    var p = document.createElement('pre'); p.id = 'js-errors'; p.textContent = errs.join('\\n');
    document.body.appendChild(p);
  });
})();
</script>"""


def copy_run(dst: Path) -> Path:
  """The frozen hopper run copied to `dst`, its policy path made absolute, without its page and its
  RUN/explain/ (so the page explains a decision itself)."""
  shutil.copytree(RUN, dst, ignore=shutil.ignore_patterns("sweep.json", "explain", "report.html"))
  summary = storage.read_json(dst / "summary.json")
  summary["config"]["policy"] = str(REPO / summary["config"]["policy"])
  storage.write_json(dst / "summary.json", summary)
  return dst


def tiny_video(run: Path, frames: int = 6) -> dict:
  """A small MP4 in RUN/video/ as `c2net video` leaves one (synthetic frames: no GL needed)."""
  writers.check_writers(("mp4",))
  y, x = np.mgrid[0:48, 0:128]
  images = [
    np.stack([(x * 2 + 20 * k) % 256, y * 5, np.full_like(x, 40 * k)], -1).astype(np.uint8)
    for k in range(frames)
  ]
  writers.write_mp4(images, run / "video" / "episode0.mp4", fps=10)
  rec = {
    "episode": 0,
    "steps": 5 * (frames - 1),
    "frames": frames,
    "return": {"uncorrected": 1.0, "corrected": 2.0},
    "fall_step": {"uncorrected": None, "corrected": None},
    "files": {"mp4": "episode0.mp4"},
  }
  storage.write_json(run / "video" / "episode0.json", rec)
  return rec


class Elements(html.parser.HTMLParser):
  """Start tags with their attributes, and the text inside <pre id="js-errors"> and <title>s."""

  def __init__(self):
    super().__init__()
    self.tags: list[tuple[str, dict]] = []
    self.titles: list[str] = []
    self.errors: str | None = None
    self._in = None

  def handle_starttag(self, tag, attrs):
    a = dict(attrs)
    self.tags.append((tag, a))
    if tag == "pre" and a.get("id") == "js-errors":
      self._in, self.errors = "errors", ""
    elif tag == "title":
      self._in = "title"
      self.titles.append("")

  def handle_endtag(self, tag):
    if tag in ("pre", "title"):
      self._in = None

  def handle_data(self, data):
    if self._in == "errors":
      self.errors += data
    elif self._in == "title":
      self.titles[-1] += data

  def find(self, tag, **attrs):
    return [a for t, a in self.tags if t == tag and all(a.get(k) == v for k, v in attrs.items())]


def parse(text: str) -> Elements:
  p = Elements()
  p.feed(text)
  return p


def chromium(tmp: Path, *args: str) -> subprocess.CompletedProcess:
  return subprocess.run(
    [
      CHROMIUM,
      "--headless",
      "--disable-gpu",
      "--no-sandbox",
      "--no-first-run",
      "--mute-audio",
      f"--user-data-dir={tmp / 'chromium-profile'}",
      *args,
    ],
    capture_output=True,
    text=True,
    timeout=180,
    close_fds=False,  # posix_spawn: no fork of this multithreaded process
  )


def dump_dom(page: Path, tmp: Path) -> Elements:
  probed = page.with_name(page.stem + ".probe.html")
  probed.write_text(page.read_text().replace("<head>", "<head>" + PROBE, 1))
  r = chromium(tmp, "--virtual-time-budget=10000", "--dump-dom", probed.as_uri())
  assert r.returncode == 0, r.stderr[-2000:]
  return parse(r.stdout)


@pytest.fixture(scope="module")
def built(tmp_path_factory):
  tmp = tmp_path_factory.mktemp("report")
  run = copy_run(tmp / "run")
  rec = tiny_video(run)
  t0 = time.perf_counter()
  page = html_page.write([run], explanations=[explain.page_explanation(run)])
  return run, page, rec, time.perf_counter() - t0


def test_page_is_self_contained_and_holds_the_runs_numbers(built):
  run, page, _, _ = built
  text = page.read_text()
  assert page == run / "report.html"
  assert not re.search(r"""(src|href)\s*=\s*["']?(https?:)?//""", text)  # nothing from the network
  assert "<link" not in text and "@import" not in text
  summary = storage.read_json(run / "summary.json")
  r = summary["heldout"]["return"]
  dom = parse(text)
  (table,) = dom.find("table", **{"class": "summary"})
  body = text[text.index('<table class="summary"') :]
  body = body[: body.index("</table>")]
  for value in (r["baseline_mean"], r["treated_mean"]):
    assert f"{value:.2f}" in body
  for lo, hi in (r["baseline_ci"], r["treated_ci"], r["diff_ci"]):
    assert f"[{lo:.2f}, {hi:.2f}]" in body
  for name in summary["heldout"]["components"]:
    assert f"component {name}" in body
  assert "fall rate" in body and "Wilson" in body
  assert "lambda = 0.25, tau = 2 chosen on validation seeds" in text
  assert "Placebo controls" in text and "permuted-210" in text  # RUN/controls/summary.md
  assert "Why the corrected action and not the uncorrected one" in text


def test_graph_has_one_titled_element_per_edge(built):
  run, page, _, _ = built
  from c2net_jax.ncm import FittedNCM
  from c2net_jax.run_dir import RunDir

  fitted = FittedNCM.load(RunDir(run).ncm())
  sub = explain.subgraph(fitted.graph, fitted.edge_weights, 0.1)
  dom = parse(page.read_text())
  edges = dom.find("g", **{"class": "edge"})
  assert len(edges) == len(sub["edges"]) > 0
  weights = {(e["source"], e["target"]): e["weight"] for e in sub["edges"]}
  for e in edges:
    assert float(e["data-weight"]) == pytest.approx(
      weights[(e["data-source"], e["data-target"])], abs=1e-4
    )
  edge_titles = [t for t in dom.titles if "NCM edge weight" in t]
  assert len(edge_titles) == len(edges)
  strongest = sub["edges"][0]
  assert any(
    t.startswith(f"{strongest['source']} (") and f"{strongest['weight']:.3f}" in t
    for t in edge_titles
  )


@pytest.mark.skipif(
  CHROMIUM is None,
  reason="headless Chromium not installed (apt-get install -y chromium; .ci/run installs it)",
)
def test_chromium_renders_the_page_without_javascript_errors(built, tmp_path):
  run, page, rec, build_s = built
  dom = dump_dom(page, tmp_path)
  assert dom.errors == "", dom.errors
  assert len(dom.find("svg", **{"class": "causal-graph"})) == 1
  assert len(dom.find("g", **{"class": "edge"})) > 0
  assert len(dom.find("table", **{"class": "summary"})) == 1
  pngs = [n for n, _ in html_page.FIGURES if (run / n).is_file()]
  figures = {a["data-name"]: a["src"] for a in dom.find("img") if "data-name" in a}
  assert sorted(figures) == sorted(pngs) == ["fall_times.png"]  # the figure the run keeps
  assert all(src.startswith("data:image/png;base64,") for src in figures.values())
  (vid,) = dom.find("video")
  assert vid["src"].startswith("data:video/mp4;base64,")
  assert vid.get("data-loaded", "").startswith("128x48"), vid.get("data-loaded")
  shot = tmp_path / "report.png"
  r = chromium(
    tmp_path, "--hide-scrollbars", f"--screenshot={shot}", "--window-size=1280,2400", page.as_uri()
  )
  assert r.returncode == 0 and shot.stat().st_size > 10_000, r.stderr[-2000:]
  from PIL import Image

  with Image.open(shot) as im:
    assert im.size == (1280, 2400)
    assert np.asarray(im.convert("L")).std() > 10  # not a blank page


@pytest.mark.skipif(CHROMIUM is None, reason="headless Chromium not installed")
def test_the_error_probe_catches_a_javascript_error(tmp_path):
  page = tmp_path / "broken.html"
  page.write_text(
    "<!DOCTYPE html><html><head></head><body><script>notDefined();</script></body></html>"
  )
  dom = dump_dom(page, tmp_path)
  assert "notDefined" in (dom.errors or "")


def test_several_runs_side_by_side_and_a_linked_video(tmp_path):
  a, b = copy_run(tmp_path / "a"), copy_run(tmp_path / "b")
  tiny_video(b)
  out = tmp_path / "pages" / "both.html"
  config = html_page.ReportConfig(inline_video_bytes=0)
  html_page.write([a, b], out, config)
  dom = parse(out.read_text())
  assert len(dom.find("section", **{"class": "run"})) == 2
  assert len(dom.find("table", **{"class": "comparison"})) == 1
  ids = [s["id"] for s in dom.find("svg", **{"class": "causal-graph"})]
  assert len(ids) == 2 and len(set(ids)) == 2
  (vid,) = dom.find("video")
  assert vid["src"] == "../b/video/episode0.mp4" and (out.parent / vid["src"]).is_file()
  assert "One decision explained" not in out.read_text()  # no explanation given and no RUN/explain/
  with pytest.raises(ValueError, match="--out"):
    html_page.write([a, b])


def test_cli_writes_the_page_and_refuses_bad_input(tmp_path, capsys):
  from c2net_jax.cli import app
  from c2net_jax.cli.common import run_app

  run = copy_run(tmp_path / "run")
  assert run_app(app, ["report", str(run), "--no-explain", "--out", str(tmp_path / "r.html")]) == 0
  text = (tmp_path / "r.html").read_text()
  assert 'data-name="fall_times.png" alt="Fall times" src="data:image/png;base64,' in text
  assert len(text) > 50_000  # the figure and the causal graph are inlined
  assert "wrote" in capsys.readouterr().out
  assert run_app(app, ["report", str(tmp_path)]) == 2
  err = capsys.readouterr().err
  assert err.startswith("c2net: error:") and "no summary.json" in err and err.count("\n") == 1
  assert run_app(app, ["report", str(run), "--threshold", "1.5", "--no-explain"]) == 2
  assert "threshold" in capsys.readouterr().err


def test_markdown_and_wilson_interval():
  out = markdown_html("## T\n\n| a | b |\n|---|---|\n| `x` | 2 |\n\n- one\n- two\n\ntext")
  assert "<h4>T</h4>" in out and "<td><code>x</code></td>" in out and "<li>two</li>" in out
  assert "<p>text</p>" in out
  lo, hi = wilson_ci(0.0, 128)
  assert lo == 0.0 and hi == pytest.approx(0.0291, abs=1e-3)
  lo, hi = wilson_ci(0.5, 100)
  assert (lo, hi) == pytest.approx((0.4038, 0.5962), abs=1e-3)
