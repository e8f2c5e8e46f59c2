"""Tests of the persistent per-campaign ILC state (atomic, checksummed, never reset silently)."""
import json
import os

import numpy as np
import pytest

from bee_ilc import ilc_state
from bee_ilc.ilc_state import IlcStateError, IlcStore

SHA_A = "a" * 64
SHA_B = "b" * 64


def _snapshot(directory):
    return {f: open(os.path.join(directory, f), "rb").read() for f in sorted(os.listdir(directory))}


def _commit(store, u, accepted=True, reason="full update", **kw):
    args = dict(record_path="/rec/flight.mcap", delta_norm=1.5, n_used=326, truncated=False, time_s=1.7e9)
    args.update(kw)
    return store.commit(u, accepted=accepted, reason=reason, **args)


def test_new_store_then_commits_and_resume_from_disk(tmp_path):
    d = str(tmp_path / "campaign")
    store = IlcStore(d, SHA_A, reference_path="config/perch_reference.npz")
    assert store.latest() == (0, None, None)
    u1 = np.arange(20.0).reshape(10, 2)
    p1 = _commit(store, u1)
    assert p1.result_iteration == 1 and p1.flown_iteration == 0 and p1.accepted
    p2 = _commit(store, None, accepted=False, reason="discarded: start X +0.0150 m", delta_norm=float("nan"))
    assert p2.result_iteration is None and p2.flown_iteration == 1
    u2 = u1 * 0.5
    _commit(store, u2, record_path="/rec/flight3.mcap", delta_norm=0.7)

    again = IlcStore(d, SHA_A)                               # a restarted server
    it, u, prov = again.latest()
    assert it == 2
    np.testing.assert_array_equal(u, u2)
    assert prov.record_path == "/rec/flight3.mcap" and prov.delta_norm == 0.7
    assert prov.reference_sha256 == SHA_A and prov.reference_path == "config/perch_reference.npz"
    hist = again.history()
    assert [h.attempt for h in hist] == [1, 2, 3]
    assert [h.accepted for h in hist] == [True, False, True]
    assert hist[1].reason.startswith("discarded") and np.isnan(hist[1].delta_norm)
    assert sorted(os.listdir(d)) == ["index.json", "ud_0001.npz", "ud_0002.npz"]   # no temp files left


def test_reference_hash_mismatch_is_an_error_not_a_reset(tmp_path):
    d = str(tmp_path)
    _commit(IlcStore(d, SHA_A), np.ones((4, 2)))
    before = _snapshot(d)
    with pytest.raises(IlcStateError, match="reference sha256"):
        IlcStore(d, SHA_B)
    assert _snapshot(d) == before


def test_truncated_ud_file_is_refused_and_left_unchanged(tmp_path):
    d = str(tmp_path)
    _commit(IlcStore(d, SHA_A), np.ones((50, 2)))
    path = os.path.join(d, "ud_0001.npz")
    data = open(path, "rb").read()
    with open(path, "wb") as fh:
        fh.write(data[: len(data) // 2])
    before = _snapshot(d)
    with pytest.raises(IlcStateError, match="checksum"):
        IlcStore(d, SHA_A)
    assert _snapshot(d) == before


@pytest.mark.parametrize("damage", ["truncate", "edit"])
def test_corrupt_index_is_refused_and_left_unchanged(tmp_path, damage):
    d = str(tmp_path)
    _commit(IlcStore(d, SHA_A), np.ones((5, 2)))
    path = os.path.join(d, "index.json")
    text = open(path).read()
    if damage == "truncate":
        text = text[: len(text) // 2]
    else:
        doc = json.loads(text)
        doc["entries"][0]["delta_norm"] = 0.001                # an edit without a new checksum
        text = json.dumps(doc)
    with open(path, "w") as fh:
        fh.write(text)
    before = _snapshot(d)
    with pytest.raises(IlcStateError, match="index"):
        IlcStore(d, SHA_A)
    assert _snapshot(d) == before


def test_missing_index_with_state_files_is_not_a_new_campaign(tmp_path):
    d = str(tmp_path)
    _commit(IlcStore(d, SHA_A), np.ones((5, 2)))
    os.remove(os.path.join(d, "index.json"))
    with pytest.raises(IlcStateError, match="missing"):
        IlcStore(d, SHA_A)
    assert os.listdir(d) == ["ud_0001.npz"]


def test_missing_ud_file_is_an_error(tmp_path):
    d = str(tmp_path)
    _commit(IlcStore(d, SHA_A), np.ones((5, 2)))
    os.remove(os.path.join(d, "ud_0001.npz"))
    with pytest.raises(IlcStateError, match="missing"):
        IlcStore(d, SHA_A)


def test_failed_write_leaves_previous_state_intact(tmp_path, monkeypatch):
    d = str(tmp_path)
    store = IlcStore(d, SHA_A)
    _commit(store, np.ones((5, 2)))
    before = _snapshot(d)

    def boom(src, dst):
        raise OSError("disk full")
    monkeypatch.setattr(ilc_state.os, "replace", boom)
    with pytest.raises(OSError, match="disk full"):
        _commit(store, np.zeros((5, 2)))
    monkeypatch.undo()
    assert _snapshot(d) == before                            # no temp file, nothing half-written
    it, u, _ = IlcStore(d, SHA_A).latest()
    assert it == 1 and np.all(u == 1.0)


def test_commit_validates_shape_and_concurrent_change(tmp_path):
    d = str(tmp_path)
    store = IlcStore(d, SHA_A)
    _commit(store, np.ones((5, 2)))
    with pytest.raises(ValueError, match="shape"):
        _commit(store, np.ones((6, 2)))
    with pytest.raises(ValueError, match="finite"):
        _commit(store, np.full((5, 2), np.nan))
    other = IlcStore(d, SHA_A)
    _commit(other, np.zeros((5, 2)))
    with pytest.raises(IlcStateError, match="changed on disk"):
        _commit(store, np.ones((5, 2)))
    with pytest.raises(ValueError, match="reference_sha256"):
        IlcStore(d, "abc")


def test_npz_bytes_are_deterministic_and_pickle_free(tmp_path):
    arrays = {"u_d": np.linspace(0.0, 1.0, 10).reshape(5, 2), "note": np.array("x")}
    assert ilc_state.npz_bytes(arrays) == ilc_state.npz_bytes(dict(reversed(list(arrays.items()))))
    path = str(tmp_path / "a.npz")
    digest = ilc_state.write_npz_atomic(path, arrays)
    assert digest == ilc_state.sha256_file(path)
    with np.load(path, allow_pickle=False) as z:
        np.testing.assert_array_equal(z["u_d"], arrays["u_d"])
    with pytest.raises(ValueError, match="object"):
        ilc_state.npz_bytes({"bad": np.array([{}], dtype=object)})


def test_guard_state_is_stored_with_its_estimate_and_restored_after_a_restart(tmp_path):
    """The divergence guard's base (estimate, its flight's delta, the step) and its step fraction
    survive a server restart with provenance; an estimate stored without them restores a fresh guard."""
    from bee_ilc.ilc import GuardState
    d = str(tmp_path / "campaign")
    store = IlcStore(d, SHA_A)
    _commit(store, np.ones((10, 2)))                           # a campaign from before the guard
    rng = np.random.default_rng(2)
    used = np.arange(10) < 7
    gs = GuardState(1, rng.standard_normal((10, 2)), rng.standard_normal((10, 7)) * used[:, None], used,
                    rng.standard_normal((10, 2)), 0.5, 1, False)
    again = IlcStore(d, SHA_A)
    assert GuardState.restore(again.latest().provenance.guard, again.latest_arrays()).base_u is None
    guard = dict(action="backtrack", norm_flown=9.1, norm_base=4.9, tolerance=float("nan"), **gs.scalars())
    _commit(again, np.full((10, 2), 2.0), reason="deteriorated", guard=guard, extra_arrays=gs.arrays())
    third = IlcStore(d, SHA_A)
    snap = third.latest()
    assert snap.iteration == 2 and snap.provenance.guard["action"] == "backtrack"
    assert snap.provenance.guard["tolerance"] is None          # strict JSON: nan stored as null
    back = GuardState.restore(snap.provenance.guard, third.latest_arrays())
    np.testing.assert_array_equal(snap.u_d, np.full((10, 2), 2.0))
    for name in ("base_u", "base_delta", "base_used", "step"):
        np.testing.assert_array_equal(getattr(back, name), getattr(gs, name))
    assert (back.base_iteration, back.fraction, back.backtracks, back.remeasure) == (1, 0.5, 1, False)
    with pytest.raises(ValueError, match="u_d"):
        _commit(third, np.ones((10, 2)), extra_arrays={"u_d": np.zeros((10, 2))})


def test_an_answer_asked_for_again_is_the_committed_one_while_it_is_in_force(tmp_path):
    """committed_answer: the server's rule for a caller that lost its answer (it died after the commit) and asks
    again for the same record flown with the same estimate: the committed entry while it is the state in force,
    else None (compute it, or refuse the stale request). The rest of the answer is kept in the index for it."""
    store = IlcStore(str(tmp_path), SHA_A)
    u1 = np.ones((4, 2))
    rms = [0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7]
    _commit(store, u1, record_path="/rec/a", delta_rms=rms, mocap_outliers_rejected=2)   # 0 -> 1 from a
    hist = IlcStore(str(tmp_path), SHA_A).history()                                        # as read back
    e = ilc_state.committed_answer(hist, "/rec/a", 0, 1)
    assert e is not None and e.attempt == 1 and e.result_iteration == 1
    assert e.delta_rms == rms and e.mocap_outliers_rejected == 2 and e.delta_norm == 1.5
    assert ilc_state.committed_answer(hist, "/rec/a", 1, 1) is None     # not asked with the estimate it flew
    assert ilc_state.committed_answer(hist, "/rec/b", 0, 1) is None     # another record: never committed
    _commit(store, None, accepted=False, reason="discarded", record_path="/rec/b", delta_norm=float("nan"),
            delta_rms=[], mocap_outliers_rejected=0)                   # b flown with 1: refused
    hist = store.history()
    assert ilc_state.committed_answer(hist, "/rec/b", 1, 1).reason == "discarded"   # refusal still in force
    assert ilc_state.committed_answer(hist, "/rec/a", 0, 1).attempt == 1            # ... and a's update
    _commit(store, u1 * 2, record_path="/rec/c")                                     # 1 -> 2 from c
    hist = store.history()
    assert ilc_state.committed_answer(hist, "/rec/a", 0, 2) is None     # a's answer is no longer the state
    assert ilc_state.committed_answer(hist, "/rec/b", 1, 2) is None     # nor b's refusal at iteration 1
    assert ilc_state.committed_answer(hist, "/rec/c", 1, 2).result_iteration == 2
    assert store.history()[0].delta_rms == rms and store.history()[2].delta_rms is None   # not given: not kept
