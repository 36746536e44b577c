"""`c2net_jax.artifact`: one file of arrays plus JSON metadata, its atomic write, its one-line errors
on damaged files, and the earlier layouts of every artifact type still loading."""

from __future__ import annotations

import json
import os
from pathlib import Path

import flax.serialization
import jax
import numpy as np
import pytest

import envs
from c2net_jax import artifact, storage
from c2net_jax.data import Transitions
from c2net_jax.graph import CausalGraph
from c2net_jax.ncm import FittedNCM
from c2net_jax.ncm.evaluation import LinearSCM
from c2net_jax.ncm.head import HeadConfig, WeightHead

RESULTS = Path(__file__).resolve().parents[1] / "experiments" / "results"

ARRAYS = {
  "f32": np.linspace(-1, 1, 12, dtype=np.float32).reshape(3, 4),
  "f64": np.asarray([np.pi, np.nan, -np.inf]),
  "i64": np.arange(5, dtype=np.int64),
  "flag": np.asarray([[True, False], [False, True]]),
  "names": np.asarray(["a", "bc"]),
  "scalar": np.asarray(7),
  "empty": np.zeros((0, 3), np.float32),
}
META = {"env": "hopper", "spec_fingerprint": None, "nested": {"x": [1, 2.5, "s"]}, "n": 3}


def _assert_same(got: dict[str, np.ndarray], want: dict[str, np.ndarray]) -> None:
  assert set(got) == set(want)
  for k, a in want.items():
    assert got[k].dtype == a.dtype and got[k].shape == a.shape, k
    np.testing.assert_array_equal(got[k], a, err_msg=k)


@pytest.mark.parametrize(
  "name,compress", [("thing.npz", False), ("thing.npz", True), ("thing.json", False)]
)
def test_round_trip(tmp_path, name, compress):
  tree = {**ARRAYS, "tree": {"a": {"b": ARRAYS["i64"]}}}
  path = artifact.save(tmp_path / name, tree, META, compress=compress)
  assert path == tmp_path / name
  if name.endswith(".npz"):
    import zipfile

    with zipfile.ZipFile(path) as z:
      kinds = {i.compress_type for i in z.infolist()}
    assert kinds == {zipfile.ZIP_DEFLATED if compress else zipfile.ZIP_STORED}
  arrays, meta = artifact.load(path)
  _assert_same(arrays, {**ARRAYS, "tree/a/b": ARRAYS["i64"]})
  assert meta == META
  assert artifact.nested(arrays)["tree"]["a"]["b"].tolist() == [0, 1, 2, 3, 4]


def test_json_container_is_a_readable_document(tmp_path):
  artifact.save(tmp_path / "g.json", {"flag": ARRAYS["flag"]}, {"n": 1}, kind="demo")
  doc = json.loads((tmp_path / "g.json").read_text())
  assert doc["kind"] == "demo" and doc["meta"] == {"n": 1}
  assert doc["arrays"]["flag"]["data"] == [[True, False], [False, True]]


def test_kind_is_checked(tmp_path):
  path = artifact.save(tmp_path / "x.npz", ARRAYS, {}, kind="transitions")
  assert artifact.load(path, kind="transitions")[1] == {}
  with pytest.raises(ValueError, match=f"^{path}: a c2net 'transitions' artifact, not 'ncm'$"):
    artifact.load(path, kind="ncm")


@pytest.mark.parametrize(
  "bad", [{"": 1}, {"a/b": 1}, {"path": 1}, {"compress": 1}, {"__artifact__": 1}]
)
def test_bad_names_are_refused(tmp_path, bad):
  with pytest.raises(ValueError, match="cannot name an artifact array"):
    artifact.save(tmp_path / "x.npz", bad, {})


def test_write_is_atomic(tmp_path, monkeypatch):
  """A save leaves only its file; a save that dies mid-write leaves the previous file whole and no
  temporary file."""
  path = artifact.save(tmp_path / "x.npz", ARRAYS, META)
  assert os.listdir(tmp_path) == ["x.npz"]
  before = path.read_bytes()

  def killed(fd):
    raise KeyboardInterrupt

  monkeypatch.setattr(os, "fsync", killed)
  with pytest.raises(KeyboardInterrupt):
    artifact.save(path, {"other": np.ones(10**5)}, {})
  assert os.listdir(tmp_path) == ["x.npz"] and path.read_bytes() == before


def _damaged(tmp_path: Path, suffix: str) -> dict[str, Path]:
  raw = artifact.save(tmp_path / f"whole{suffix}", ARRAYS, META).read_bytes()
  paths = {k: tmp_path / f"{k}{suffix}" for k in ("truncated", "empty", "foreign")}
  paths["truncated"].write_bytes(raw[: len(raw) // 2])
  paths["empty"].write_bytes(b"")
  paths["foreign"].write_bytes(b"PK\x03\x04 not really a zip" if suffix == ".json" else b"[1, 2]")
  return paths


@pytest.mark.parametrize("suffix", [".npz", ".json"])
@pytest.mark.parametrize("kind", ["truncated", "empty", "foreign"])
def test_damaged_file_is_one_line_naming_it(tmp_path, suffix, kind):
  path = _damaged(tmp_path, suffix)[kind]
  with pytest.raises(ValueError) as e:
    artifact.load(path)
  message = str(e.value)
  assert message.startswith(f"{path}: ") and "\n" not in message, message


def test_non_artifact_json_is_refused(tmp_path):
  (tmp_path / "list.json").write_text("[1, 2]")
  with pytest.raises(ValueError, match="list.json: not a c2net artifact"):
    artifact.load(tmp_path / "list.json")
  (tmp_path / "other.json").write_text('{"format": "something-else", "version": 1}')
  with pytest.raises(ValueError, match="other.json: not a c2net artifact"):
    artifact.load(tmp_path / "other.json")
  storage.write_npz(
    tmp_path / "future.npz",
    __artifact__=np.asarray(json.dumps({"format": artifact.FORMAT, "version": 99, "meta": {}})),
  )
  with pytest.raises(ValueError, match="future.npz: artifact version 99"):
    artifact.load(tmp_path / "future.npz")
  with pytest.raises(FileNotFoundError, match="no file at"):
    artifact.load(tmp_path / "missing.npz")


# --- the artifact types ---------------------------------------------------------------------------


@pytest.fixture(scope="module")
def spec():
  return envs.spec("causal_chain")


@pytest.fixture(scope="module")
def transitions(spec):
  rng = np.random.default_rng(0)
  n = 50
  f32 = lambda *shape: rng.normal(size=shape).astype(np.float32)  # noqa: E731
  return Transitions(
    obs=f32(n, spec.obs_size),
    action=f32(n, spec.action_size),
    next_obs=f32(n, spec.obs_size),
    rewards=f32(n, spec.num_rewards),
    done=np.zeros(n, np.float32),
    episode_id=np.arange(n) // 10,
    returns=f32(n, spec.num_rewards),
    spec=spec,
    meta={"policy": "random", "seed": 0},
  )


def _assert_same_transitions(a: Transitions, b: Transitions) -> None:
  for name in ("obs", "action", "next_obs", "rewards", "done", "episode_id", "returns"):
    np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
  assert a.spec == b.spec and a.meta == b.meta


def test_transitions_round_trip_and_old_layout(tmp_path, transitions):
  _assert_same_transitions(Transitions.load(transitions.save(tmp_path / "t.npz")), transitions)
  arrays = {k: v for k, v in vars(transitions).items() if k not in ("spec", "meta")}
  storage.write_npz(  # the layout before artifacts had a header
    tmp_path / "old.npz",
    spec_json=np.asarray(json.dumps(storage.jsonable(transitions.spec.to_dict()))),
    meta_json=np.asarray(json.dumps(transitions.meta)),
    **arrays,
  )
  _assert_same_transitions(Transitions.load(tmp_path / "old.npz"), transitions)


def test_types_name_damaged_and_foreign_files(tmp_path, transitions):
  path = transitions.save(tmp_path / "t.npz")
  raw = path.read_bytes()
  path.write_bytes(raw[: len(raw) // 3])
  with pytest.raises(
    ValueError, match=f"^{path}: not a readable .npz file \\(truncated or empty\\?\\)$"
  ):
    Transitions.load(path)
  other = artifact.save(tmp_path / "o.npz", {"x": np.ones(3)}, {}, kind="transitions")
  with pytest.raises(ValueError, match=f"^{other} is not a c2net transitions file \\(KeyError: "):
    Transitions.load(other)
  other = artifact.save(tmp_path / "o.npz", {"x": np.ones(3)}, {})
  with pytest.raises(ValueError, match="o.npz: a c2net artifact of no kind, not 'transitions'$"):
    Transitions.load(other)
  with pytest.raises(ValueError, match="a c2net 'causal_graph' artifact, not 'transitions'"):
    Transitions.load(_graph(transitions.spec).save(tmp_path / "g.npz"))
  ncm = tmp_path / "ncm"
  ncm.mkdir()
  (ncm / "ncm.npz").write_bytes(b"")
  with pytest.raises(ValueError, match=f"^{ncm / 'ncm.npz'}: not a readable .npz file"):
    FittedNCM.load(ncm)
  with pytest.raises(FileNotFoundError, match="no fitted NCM in"):
    FittedNCM.load(tmp_path / "nothing")


def _graph(spec) -> CausalGraph:
  rng = np.random.default_rng(1)
  shape = (len(spec.input_names), len(spec.output_names))
  adjacency = rng.random(shape) < 0.4
  meta = {"test": "fisherz", "alpha": 0.01}
  return CausalGraph.for_spec(spec, adjacency, rng.random(shape), rng.random(shape) * 1e-3, meta)


def test_graph_round_trip_and_old_layout(tmp_path, spec):
  graph = _graph(spec)
  again = CausalGraph.load(graph.save(tmp_path / "graph.json"))
  np.testing.assert_array_equal(again.adjacency, graph.adjacency)
  np.testing.assert_allclose(again.score, graph.score, atol=5e-7)
  np.testing.assert_allclose(again.pvalue, graph.pvalue, rtol=1e-5)
  assert again.meta == graph.meta and again.input_names == graph.input_names
  old = {  # the layout before artifacts had a header: the matrices in the document
    "input_names": list(graph.input_names),
    "output_names": list(graph.output_names),
    "n_state": graph.n_state,
    "adjacency": graph.adjacency.astype(int).tolist(),
    "score": again.score.astype(np.float64).tolist(),
    "pvalue": again.pvalue.tolist(),
    "meta": graph.meta,
  }
  storage.write_json(tmp_path / "old.json", old, indent=None)
  legacy = CausalGraph.load(tmp_path / "old.json")
  for name in ("adjacency", "score", "pvalue"):
    np.testing.assert_array_equal(getattr(legacy, name), getattr(again, name))
  (tmp_path / "cut.json").write_text((tmp_path / "graph.json").read_text()[:-40])
  with pytest.raises(ValueError, match="cut.json: not a readable JSON file"):
    CausalGraph.load(tmp_path / "cut.json")


def test_old_weight_head_layout_loads(tmp_path):
  params = {"Dense_0": {"kernel": np.ones((3, 4), np.float32), "bias": np.zeros(4, np.float32)}}
  scales = {"s_mean": [0.0] * 3, "s_std": [1.0] * 3, "w_mean": [[0.5]] * 2, "w_std": [[2.0]] * 2}
  (tmp_path / "head.msgpack").write_bytes(flax.serialization.msgpack_serialize(params))
  doc = {"config": HeadConfig(hidden=(4,)).to_dict(), **scales, "fidelity": {"r2_state": 0.5}}
  storage.write_json(tmp_path / "head.json", {**doc, "meta": {"env": "hopper"}})
  head = WeightHead.load(tmp_path)
  assert head.config.hidden == (4,) and head.fidelity == {"r2_state": 0.5}
  np.testing.assert_array_equal(head.params["Dense_0"]["kernel"], params["Dense_0"]["kernel"])
  assert head.w_std.shape == (2, 1) and head.meta == {"env": "hopper"}
  again = WeightHead.load(head.save(tmp_path / "new"))
  assert os.listdir(tmp_path / "new") == ["head.npz"]
  np.testing.assert_array_equal(again.w_mean, head.w_mean)
  assert again.config == head.config and again.meta == head.meta
  (tmp_path / "head.msgpack").write_bytes(b"\x93")
  with pytest.raises(ValueError, match="head.msgpack: not a readable msgpack file"):
    WeightHead.load(tmp_path)


# An earlier version's NCM (params.msgpack, ncm.json and graph.json; no identity), kept for the tests.
LEGACY_NCM = Path(__file__).resolve().parent / "data" / "pre-fingerprint-ncm" / "ncm"
COMMITTED_NCMS = sorted(RESULTS.glob("paper/*/stages/fit-*/ncm")) + [LEGACY_NCM]


@pytest.mark.parametrize(
  "directory", COMMITTED_NCMS, ids=lambda p: "legacy" if p == LEGACY_NCM else p.parents[2].name
)
def test_committed_ncm_loads_and_saves_again(tmp_path, directory):
  """A committed NCM, in either layout (one ncm.npz, or an earlier version's params.msgpack, ncm.json
  and graph.json), loads with the weights its run's summary (or an old ncm.json) records, and saved
  again as one artifact it loads the same."""
  old = FittedNCM.load(directory)
  if directory != LEGACY_NCM:
    summary = storage.read_json(directory.parents[2] / "summary.json")
    np.testing.assert_allclose(
      old.precomputed_weights, summary["precomputed_weights"]["W"], rtol=1e-6
    )
  else:
    assert (directory / "ncm.json").exists()
  if (directory / "ncm.json").exists():
    recorded = storage.read_json(directory / "ncm.json")
    np.testing.assert_array_equal(old.precomputed_weights, recorded["precomputed_weights"])
    assert old.weights_dict() == recorded["weights"]
  new = FittedNCM.load(old.save(tmp_path / "ncm"))
  assert new.config == old.config and new.meta == old.meta
  for a, b in zip(jax.tree.leaves(new.params), jax.tree.leaves(old.params), strict=True):
    np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
  np.testing.assert_array_equal(new.graph.adjacency, old.graph.adjacency)
  np.testing.assert_array_equal(new.graph.score, old.graph.score)


@pytest.mark.parametrize(
  "path", sorted(RESULTS.glob("paper/*/stages/fit-*/scm.npz")) + [LEGACY_NCM.parent / "scm.npz"]
)
def test_committed_scm_loads(tmp_path, path):
  scm = LinearSCM.load(path)
  assert scm.coef.shape[1] == len(scm.scale) and scm.n_state < len(scm.scale)
  again = LinearSCM.load(scm.save(tmp_path / "scm.npz"))
  np.testing.assert_array_equal(again.coef, scm.coef)
  assert (again.n_state, again.edges) == (scm.n_state, scm.edges)


@pytest.mark.parametrize("path", sorted(RESULTS.glob("graphs/*/graph*.json")), ids=str)
def test_committed_graphs_load(path):
  graph = CausalGraph.load(path)
  assert graph.num_edges == len(storage.read_json(path)["edges"])
