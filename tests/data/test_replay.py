"""Replay ring buffer: ring order, sampling, determinism, pickle-free save/load."""

import numpy as np
import pytest

from pglab.data import ReplayBuffer


def _transition(i, obs_dim=3, act_dim=2):
    return (np.full(obs_dim, i, np.float32), np.full(act_dim, -i, np.float32), float(i),
            np.full(obs_dim, i + 0.5, np.float32), i % 3 == 0, i % 5 == 0)


def _fill(rb, n, start=0):
    for i in range(start, start + n):
        rb.add(*_transition(i, rb.obs_dim, rb.act_dim))


def test_ring_overwrite_drops_oldest():
    rb = ReplayBuffer(3, 2, capacity=10)
    _fill(rb, 10)
    assert len(rb) == 10 and rb.ptr == 0
    _fill(rb, 4, start=10)  # capacity + 4 adds
    assert len(rb) == 10 and rb.ptr == 4
    stored = sorted(rb.reward.tolist())
    assert stored == list(range(4, 14))  # 0..3 are gone
    np.testing.assert_array_equal(rb.reward[:4], [10, 11, 12, 13])  # overwrote oldest slots
    np.testing.assert_array_equal(rb.obs[:, 0], rb.reward)
    np.testing.assert_array_equal(rb.next_obs[:, 0], rb.reward + 0.5)
    np.testing.assert_array_equal(rb.terminated, rb.reward % 3 == 0)
    np.testing.assert_array_equal(rb.truncated, rb.reward % 5 == 0)


def test_sample_only_from_filled_part_and_consistent_rows():
    rb = ReplayBuffer(3, 2, capacity=100, seed=1)
    _fill(rb, 7, start=1)  # rewards 1..7; unfilled rows are zeros
    s = rb.sample(5000)
    assert set(s) == {"obs", "action", "reward", "next_obs", "terminated", "truncated"}
    assert s["obs"].shape == (5000, 3) and s["action"].shape == (5000, 2)
    assert s["reward"].shape == s["terminated"].shape == s["truncated"].shape == (5000,)
    assert s["obs"].dtype == np.float32 and s["terminated"].dtype == bool
    assert set(s["reward"].tolist()) == set(range(1, 8))  # all filled rows, no empty one
    counts = np.bincount(s["reward"].astype(int), minlength=8)[1:]
    assert counts.min() > 5000 / 7 * 0.8  # roughly uniform
    np.testing.assert_array_equal(s["obs"][:, 0], s["reward"])
    np.testing.assert_array_equal(s["action"][:, 0], -s["reward"])
    np.testing.assert_array_equal(s["terminated"], s["reward"] % 3 == 0)
    s["obs"][:] = -1  # a copy: the buffer is not changed
    assert rb.obs[:7].min() >= 1


def test_sample_deterministic_given_seed():
    a, b, c = (ReplayBuffer(3, 2, capacity=50, seed=s) for s in (3, 3, 4))
    for rb in (a, b, c):
        _fill(rb, 30)
    sa, sb, sc = a.sample(64), b.sample(64), c.sample(64)
    for k in sa:
        np.testing.assert_array_equal(sa[k], sb[k])
    assert not np.array_equal(sa["reward"], sc["reward"])


@pytest.mark.parametrize("n", [3, 7, 25])  # within, across the wrap, more than capacity
def test_add_batch_equals_repeated_add(n):
    one, many = ReplayBuffer(3, 2, capacity=10, seed=0), ReplayBuffer(3, 2, capacity=10, seed=0)
    _fill(one, 5)
    _fill(many, 5)
    _fill(one, n, start=5)
    rows = [_transition(i) for i in range(5, 5 + n)]
    many.add_batch(*(np.array([r[j] for r in rows]) for j in range(6)))
    assert (len(one), one.ptr) == (len(many), many.ptr)
    for f in ("obs", "action", "reward", "next_obs", "terminated", "truncated"):
        np.testing.assert_array_equal(getattr(one, f), getattr(many, f))


def test_save_load_round_trip_exact(tmp_path):
    rb = ReplayBuffer(3, 2, capacity=20, seed=11, dtype=np.float64)
    _fill(rb, 27)  # wrapped
    rb.sample(13)  # advance the generator: its state must be saved too
    path = rb.save(tmp_path / "sub" / "replay.npz")
    assert path == tmp_path / "sub" / "replay.npz"
    assert not [p for p in path.parent.iterdir() if p.name != "replay.npz"]  # no temp left
    with np.load(path, allow_pickle=False) as z:  # pickle-free file
        assert z["rng_state"].dtype.kind == "U"
        assert z["obs"].dtype == np.float64
    back = ReplayBuffer.load(path)
    assert (len(back), back.ptr, back.capacity, back.dtype) == (20, 7, 20, np.float64)
    for f in ("obs", "action", "reward", "next_obs", "terminated", "truncated"):
        np.testing.assert_array_equal(getattr(rb, f), getattr(back, f))
    for _ in range(3):
        x, y = rb.sample(32), back.sample(32)
        for k in x:
            np.testing.assert_array_equal(x[k], y[k])
    # both continue identically after further adds
    _fill(rb, 3, start=100)
    _fill(back, 3, start=100)
    np.testing.assert_array_equal(rb.sample(8)["reward"], back.sample(8)["reward"])


def test_save_load_partial_and_empty(tmp_path):
    rb = ReplayBuffer(4, 1, capacity=1000, seed=2)
    _fill(rb, 6)
    back = ReplayBuffer.load(rb.save(tmp_path / "p.npz"))
    assert (len(back), back.ptr, back.capacity) == (6, 6, 1000)
    np.testing.assert_array_equal(rb.obs, back.obs)
    np.testing.assert_array_equal(rb.sample(10)["obs"], back.sample(10)["obs"])
    empty = ReplayBuffer.load(ReplayBuffer(4, 1, capacity=5).save(tmp_path / "e.npz"))
    assert len(empty) == 0 and empty.obs_dim == 4 and empty.act_dim == 1


def test_load_rejects_bad_files(tmp_path):
    np.savez(tmp_path / "x.npz", obs=np.zeros((1, 1)))
    with pytest.raises(ValueError, match="missing"):
        ReplayBuffer.load(tmp_path / "x.npz")
    np.savez(tmp_path / "obj.npz", obs=np.array([{"a": 1}], dtype=object))
    with pytest.raises(ValueError):  # numpy refuses object arrays without pickle
        ReplayBuffer.load(tmp_path / "obj.npz")


def test_bad_shapes_raise():
    rb = ReplayBuffer(3, 2, capacity=5)
    good = _transition(0)
    for pos, name, bad in [(0, "obs", np.zeros(4)), (1, "action", np.zeros(3)),
                           (2, "reward", np.zeros(2)), (3, "next_obs", np.zeros((1, 3))),
                           (4, "terminated", [True, False]), (5, "truncated", np.zeros(2))]:
        args = list(good)
        args[pos] = bad
        with pytest.raises(ValueError, match=name):
            rb.add(*args)
    with pytest.raises(ValueError, match="terminated"):
        rb.add(*good[:4], 0.5, False)
    with pytest.raises(ValueError, match="action"):
        rb.add_batch(np.zeros((2, 3)), np.zeros((3, 2)), np.zeros(2), np.zeros((2, 3)),
                     np.zeros(2, bool), np.zeros(2, bool))
    with pytest.raises(ValueError, match="obs"):
        rb.add_batch(np.zeros(3), np.zeros((1, 2)), np.zeros(1), np.zeros((1, 3)),
                     np.zeros(1, bool), np.zeros(1, bool))
    assert len(rb) == 0  # nothing half-written
    with pytest.raises(ValueError, match="empty"):
        rb.sample(1)
    rb.add(*good)
    with pytest.raises(ValueError, match="batch_size"):
        rb.sample(0)
    for kw in ({"obs_dim": 0, "act_dim": 1}, {"obs_dim": 1, "act_dim": 0},
               {"obs_dim": 1, "act_dim": 1, "capacity": 0}):
        with pytest.raises(ValueError, match=next(k for k, v in kw.items() if v == 0)):
            ReplayBuffer(**kw)
    with pytest.raises(ValueError, match="dtype"):
        ReplayBuffer(1, 1, dtype=np.int32)


def test_sample_packed_is_the_same_draw_as_sample(tmp_path):
    """The packed minibatch (obs | action | reward | next_obs | terminated) holds exactly the
    rows `sample` draws with the same generator state, also after the ring wrapped, after
    add_batch and after a save/load round trip."""
    rb = ReplayBuffer(3, 2, capacity=8, seed=7)
    _fill(rb, 11)
    obs, act, rew, nxt, term, trunc = (np.stack(x) for x in zip(
        *[_transition(i) for i in range(11, 14)]))
    rb.add_batch(obs, act, rew, nxt, term, trunc)
    rb.save(tmp_path / "rb.npz")
    for buf in (rb, ReplayBuffer.load(tmp_path / "rb.npz")):
        state = buf.rng.bit_generator.state
        s = buf.sample(32)
        buf.rng.bit_generator.state = state
        p = buf.sample_packed(32)
        expected = np.concatenate([s["obs"], s["action"], s["reward"][:, None], s["next_obs"],
                                   s["terminated"][:, None].astype(np.float32)], axis=1)
        np.testing.assert_array_equal(p, expected)
        assert set(s["reward"].tolist()) <= set(range(6, 14))
