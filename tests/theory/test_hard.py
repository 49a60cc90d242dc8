"""Li et al.'s hard instance: construction, lumping, flow vs discrete PG, NPG, theory.md §5.

The expected numbers are theory.md §5 "Validation" (a numpy/float64 computation of the same
instance) and Li et al.'s Lemma 1.
"""

import json
import math

import jax
import jax.numpy as jnp
import mpmath as mp
import numpy as np
import pytest

import pglab.theory  # noqa: F401  (float64)
from pglab.theory import hard
from pglab.theory.driver import run
from pglab.theory.evaluation import evaluate, optimal, softmax_policy
from pglab.theory.hard import (
    HardParams, discrete_pg_crossing_times, flow_crossing_times, hard_mdp, hard_study,
    hard_validation, lemma1_optimal_values, make_problem, npg_iterations, npg_step,
    per_state_gradient, plot_hard, regime_num_states, softmax_pg_step_lumped,
    unlumped_hard_mdp,
)

TINY_SIZES = {"s1": 2, "s2": 3, "booster": 2, "filler": 3}


def tiny_params(H=4):
    return HardParams(H=H, num_states=100.0, strict=False)


# --- construction ---------------------------------------------------------------------

@pytest.mark.parametrize("H,N,modified", [(6, 1e9, True), (10, 1e12, True), (8, 1e9, False)])
def test_lemma1_optimal_values(H, N, modified):
    params = HardParams(H=H, num_states=N, modified=modified)
    mdp, lay = hard_mdp(params)
    v, _, pi = optimal(mdp)
    ref = lemma1_optimal_values(params, lay)
    np.testing.assert_allclose(np.asarray(v), ref, rtol=0, atol=1e-12)
    g = params.gamma
    assert ref[lay.key(3)] == pytest.approx(g ** 6)
    assert ref[lay.s2] == pytest.approx(g ** 4) and ref[lay.adjoint[H - 1]] == pytest.approx(
        g ** (2 * H + 1))
    # a1 is optimal wherever it is allowed (Lemma 1)
    mask = np.asarray(mdp.mask)
    assert (np.asarray(pi).argmax(1)[mask[:, 1]] == 1).all()
    np.testing.assert_allclose(make_problem(params).vstar, ref, atol=1e-12)


def test_layout_weights_and_rho():
    params = HardParams(H=10, num_states=1e9)
    mdp, lay = hard_mdp(params)
    w = np.asarray(lay.weights)
    assert mdp.num_states == lay.num_lumped == 42
    assert w.sum() == pytest.approx(1e9, rel=1e-12)
    np.testing.assert_allclose(np.asarray(mdp.rho), w / 1e9)
    assert w[lay.booster[4]] == pytest.approx(0.95 * 0.0189 * 1e9)
    assert w[lay.filler] / 1e9 == pytest.approx(0.497, abs=0.001)  # theory.md: about 50%
    # every index used exactly once
    idx = [lay.state0, *lay.primary, *lay.adjoint, lay.s1, lay.s2, *lay.booster,
           *lay.adjoint_booster, lay.filler]
    assert sorted(idx) == list(range(42))
    assert lay.key(1) == lay.s1 and lay.key(2) == lay.s2 and lay.key(3) == lay.primary[0]
    mask = np.asarray(mdp.mask)
    assert mask[lay.state0].sum() == 1 and mask[lay.primary[0]].sum() == 3
    assert mask[lay.booster[0]].sum() == 1 and mask[lay.booster[2]].sum() == 2
    assert hard_mdp(HardParams(H=10, num_states=1e9, modified=False))[0].mask[
        lay.booster[2]].sum() == 1


def test_rewards_and_transitions_follow_section3():
    params = HardParams(H=6, num_states=1e9)
    mdp, lay = hard_mdp(params)
    P, r = np.asarray(mdp.P), np.asarray(mdp.r)
    g, p = params.gamma, params.p
    tau = lambda s: 0.5 * g ** (2 * s / 3)  # noqa: E731
    rew = lambda s: 0.5 * g ** (2 * s / 3 + 5 / 6)  # noqa: E731
    s, i, zero = 4, lay.key(4), lay.state0
    assert r[i, 0] == pytest.approx(rew(s) + g ** 2 * p * tau(s - 2)) and P[i, 0, zero] == 1
    assert r[i, 1] == 0 and P[i, 1, lay.adjoint[s - 2]] == 1  # a1 → (s−1)̄
    assert r[i, 2] == pytest.approx(rew(s))
    assert P[i, 2, lay.adjoint[s - 3]] == pytest.approx(p)  # a2 → (s−2)̄ w.p. p
    assert P[i, 2, zero] == pytest.approx(1 - p)
    assert r[lay.adjoint[2], 0] == pytest.approx(g * tau(3)) and P[lay.adjoint[2], 1, lay.key(3)]
    assert P[lay.adjoint[0], 1, lay.s1] == 1 and P[lay.adjoint[1], 1, lay.s2] == 1
    np.testing.assert_allclose(r[lay.s1, :2], [-g ** 2, g ** 2])
    np.testing.assert_allclose(r[lay.s2, :2], [-g ** 4, g ** 4])
    b, bb = lay.booster[s - 1], lay.adjoint_booster[s - 1]
    assert r[b, 0] == pytest.approx(0.9 * g * tau(s)) and P[b, 0, i] == pytest.approx(0.1)
    assert r[bb, 0] == pytest.approx(0.9 * g ** 2 * tau(s))
    assert P[bb, 0, lay.adjoint[s - 1]] == pytest.approx(0.1) and P[bb, 1, lay.adjoint[s - 1]]
    assert P[lay.booster[0], 1, lay.s1] == 1 and not np.asarray(mdp.mask)[lay.booster[0], 0]


@pytest.mark.parametrize("kwargs,field", [
    (dict(H=2), "H"),
    (dict(H=6.0), "H"),
    (dict(H=10, num_states=1e5), "num_states"),
    (dict(H=4), "gamma"),
    (dict(c_p=0.01), "c_p"),
    (dict(c_b2=1.0), "c_b2"),
    (dict(c_b1=1e-3), "c_b1"),
    (dict(c_m=1.2), "c_m"),
    (dict(c_h=0.3, gamma=0.97), "c_h"),
    (dict(num_states=float("nan")), "num_states"),
    (dict(modified="yes"), "modified"),
    (dict(H=4, num_states=10.0, strict=False), "num_states"),
])
def test_bad_params_name_the_field(kwargs, field):
    with pytest.raises(ValueError, match=rf"^{field}\b"):
        HardParams(**kwargs)


def test_bad_sizes_and_arguments():
    with pytest.raises(ValueError, match="sizes"):
        unlumped_hard_mdp(tiny_params(), {**TINY_SIZES, "s2": 2.5})
    with pytest.raises(ValueError, match="sizes"):
        hard_mdp(tiny_params(), {"s1": 1, "s2": 1})
    with pytest.raises(ValueError, match="regime"):
        regime_num_states(10, "asymptotic")
    with pytest.raises(ValueError, match="step_size"):
        flow_crossing_times(make_problem(tiny_params(), TINY_SIZES), step_size=-1.0)


# --- lumping --------------------------------------------------------------------------

def _lumped_run(step, theta, n):
    body = jax.jit(lambda th, _: (step(th), None))
    return jax.lax.scan(body, theta, None, length=n)[0]


def test_lumped_softmax_pg_equals_unlumped():
    params = tiny_params()
    unl, member_of = unlumped_hard_mdp(params, TINY_SIZES)
    lumped, lay = hard_mdp(params, TINY_SIZES)
    assert unl.num_states == len(member_of) == 31
    eta, iters = 2.0, 300
    ref = np.asarray(run("softmax-pg", unl, iters, step_size=eta).state["theta"])
    inv_w = jnp.asarray(hard.inverse_weights(lay))
    theta = _lumped_run(lambda th: softmax_pg_step_lumped(th, lumped, inv_w, eta),
                        jnp.zeros(lumped.r.shape), iters)
    expanded = np.asarray(theta)[member_of]
    mask = np.asarray(unl.mask)
    assert np.abs(ref[mask]).max() > 1.0  # the policies did move
    np.testing.assert_allclose(expanded[mask], ref[mask], rtol=0, atol=1e-12)
    # The naive lumped run (gradient w.r.t. the shared logit) is a different dynamics.
    naive = np.asarray(run("softmax-pg", lumped, iters, step_size=eta).state["theta"])
    assert np.abs(naive[member_of][mask] - ref[mask]).max() > 1e-2


def test_lumped_npg_equals_unlumped():
    params = tiny_params()
    unl, member_of = unlumped_hard_mdp(params, TINY_SIZES)
    lumped, _ = hard_mdp(params, TINY_SIZES)
    ref = np.asarray(run("npg", unl, 40, step_size=1.0).state["theta"])
    theta = _lumped_run(lambda th: npg_step(th, lumped, 1.0), jnp.zeros(lumped.r.shape), 40)
    mask = np.asarray(unl.mask)
    np.testing.assert_allclose(np.asarray(theta)[member_of][mask], ref[mask], rtol=1e-12,
                               atol=1e-10)


def test_flow_rhs_and_jacobian_match_jax():
    pr = make_problem(HardParams(H=6, num_states=1e9))
    fs = hard._FlowSystem(pr, pr.step_size, pr.taus, 0.07, 0.15)
    x = np.random.default_rng(0).normal(size=fs.n) * 4
    E, free, inv_w = jnp.asarray(fs.E), jnp.asarray(fs.free), jnp.asarray(pr.inv_w)

    def f(x):
        th = (E @ x).reshape(fs.S, fs.A)
        return (pr.step_size * per_state_gradient(th, pr.mdp, inv_w)).reshape(-1)[free]

    g = np.asarray(jax.jit(f)(jnp.asarray(x)))
    np.testing.assert_allclose(fs.rhs(x), g, rtol=1e-10, atol=1e-14 * np.abs(g).max())
    J = np.asarray(jax.jit(jax.jacfwd(f))(jnp.asarray(x)))
    np.testing.assert_allclose(fs.jac(x), J, rtol=0, atol=1e-10 * np.abs(J).max())


# --- the flow's right-hand side against extended precision -------------------------------

def _mp_flow_rhs(pr, eta, theta, dps):
    """η × one unlumped member's softmax gradient, d_μ(member)·π·A/(1−γ), at `dps` digits.

    Independent of pglab's evaluation: the MDP is rebuilt here from Li et al.'s §3 and Step 7
    definitions with rewards, τ_s and p computed in mpmath (the float64 `hard_mdp` rounds
    γτ_s and 0.9γ²τ_s separately, which is itself a 1e-17 defect), and V, Q, A = Q − V and
    d_μ come from the generic Bellman and visitation equations solved by mpmath's LU. A
    member's visitation is its class's divided by the class size (μ uniform over |S|; the
    lumping is tested against the unlumped MDP above). Only the index map and class sizes
    are taken from pglab's layout.
    """
    params, lay = pr.params, pr.layout
    H = params.H
    with mp.workdps(dps):
        g = mp.mpf(params.gamma)
        p = mp.mpf(params.c_p) * (1 - g)
        tau = lambda s: g ** (mp.mpf(2 * s) / 3) / 2  # noqa: E731
        rew = lambda s: g ** (mp.mpf(2 * s) / 3 + mp.mpf(5) / 6) / 2  # noqa: E731
        nine, tenth = mp.mpf(9) / 10, mp.mpf(1) / 10
        key = lambda s: lay.s1 if s == 1 else lay.s2 if s == 2 else lay.primary[s - 3]  # noqa
        adj = lambda s: lay.adjoint[s - 1]  # noqa: E731
        z = lay.state0
        acts = {z: {0: (0, [(z, 1)])}, lay.filler: {0: (0, [(z, 1)])},
                lay.s1: {0: (-g ** 2, [(z, 1)]), 1: (g ** 2, [(z, 1)])},
                lay.s2: {0: (-g ** 4, [(z, 1)]), 1: (g ** 4, [(z, 1)])}}
        for s in range(3, H + 1):
            acts[key(s)] = {0: (rew(s) + g ** 2 * p * tau(s - 2), [(z, 1)]),
                            1: (0, [(adj(s - 1), 1)]),
                            2: (rew(s), [(adj(s - 2), p), (z, 1 - p)])}
        for s in range(1, H + 1):
            acts[adj(s)] = {0: (g * tau(s), [(z, 1)]), 1: (0, [(key(s), 1)])}
            b, bb = lay.booster[s - 1], lay.adjoint_booster[s - 1]
            acts[b] = {1: (0, [(key(s), 1)])}
            acts[bb] = {1: (0, [(adj(s), 1)])}
            if params.modified:
                if s >= 3:
                    acts[b][0] = (nine * g * tau(s), [(z, nine), (key(s), tenth)])
                acts[bb][0] = (nine * g ** 2 * tau(s), [(z, nine), (adj(s), tenth)])
        S = lay.num_lumped
        assert sorted(acts) == list(range(S))
        w = [mp.mpf(x) for x in lay.weights]
        pi = {}
        for st, table in acts.items():
            e = {a: mp.exp(mp.mpf(float(theta[st, a]))) for a in table}
            tot = mp.fsum(e.values())
            pi[st] = {a: x / tot for a, x in e.items()}
        M, r_pi = mp.eye(S), mp.matrix(S, 1)
        for st, table in acts.items():
            for a, (r, dest) in table.items():
                r_pi[st] += pi[st][a] * r
                for j, q in dest:
                    M[st, j] -= g * pi[st][a] * q
        v = mp.lu_solve(M, r_pi)
        d = (1 - g) * mp.lu_solve(M.T, mp.matrix([x / mp.fsum(w) for x in w]))
        out = np.zeros((S, 3))
        for st, table in acts.items():
            for a, (r, dest) in table.items():
                if w[st] > 0:
                    q = r + g * mp.fsum(pq * v[j] for j, pq in dest)
                    out[st, a] = float(eta * d[st] / w[st] * pi[st][a] * (q - v[st]) / (1 - g))
        return out


@pytest.mark.parametrize("H,times", [(12, (1e19, 1e27, 1e32)), (14, (1e22, 1e31, 1e38))])
def test_flow_rhs_matches_extended_precision_along_the_path(H, times):
    # Before state s crosses, B_s̄'s Q(a0) − Q(a1) ∝ π(a1|s̄) ~ e⁻⁵⁰: formed as a difference of
    # float64 Q values it is a 1e-17 residue, off by up to 1e8 (and more later) at t ≥ 1e31.
    pr = make_problem(HardParams(H=H, num_states=regime_num_states(H, "theorem")))
    run = flow_crossing_times(pr, rtol=1e-5, atol=1e-7, t_max=1.01 * max(times),
                              snapshots=times)
    snaps = run.extra["snapshots"]
    assert [t >= u for (t, _), u in zip(snaps, times)] == [True] * len(times)
    fs = hard._FlowSystem(pr, pr.step_size, pr.taus, 0.07, 0.15)
    worst_naive = 0.0
    for _, theta in snaps:
        x = fs.reduce(theta)
        theta = fs.theta(x)
        pi = fs.ev.policy(theta)
        # Enough digits to keep 25 after cancelling the smallest probability's worth.
        dps = 25 + math.ceil(-math.log10(pi[fs.mask].min()))
        ref = _mp_flow_rhs(pr, pr.step_size, theta, dps).reshape(-1)[fs.free]
        ref_more = _mp_flow_rhs(pr, pr.step_size, theta, dps + 20).reshape(-1)[fs.free]
        np.testing.assert_allclose(ref, ref_more, rtol=1e-12, atol=0)
        assert (ref != 0).all()
        got = fs.rhs(x)
        np.testing.assert_allclose(got, ref, rtol=1e-8, atol=0)
        # The generic float64 evaluation (Q differences) at the same point.
        _, _, _, adv, d = fs.ev.evaluate(pi)
        naive = ((fs.c * d)[:, None] * pi * adv).reshape(-1)[fs.free]
        worst_naive = max(worst_naive, np.max(np.abs(naive - ref) / np.abs(ref)))
    # The points are ones where cancellation matters, so the check above can fail.
    assert worst_naive > 1e3


# --- flow vs discrete -----------------------------------------------------------------

@pytest.mark.slow
def test_flow_matches_discrete_pg():
    rows = hard_validation()
    got = {(r["multiplier"], r["criterion"]): r["rel_diff"] for r in rows}
    # at η₀ every crossing (t up to 2.6e5), at 8η₀ also both gap criteria
    assert {(1.0, c) for c in "1234"} <= set(got)
    assert {(8.0, "mean"), (8.0, "max")} <= set(got)
    assert max(got.values()) <= 1e-3
    assert max(v for (m, _), v in got.items() if m == 1.0) <= 1e-4


def test_flow_independent_of_clock_switch():
    pr = make_problem(tiny_params(), TINY_SIZES)
    a = flow_crossing_times(pr, step_size=8 * pr.step_size)
    b = flow_crossing_times(pr, step_size=8 * pr.step_size, t_start=500.0, rtol=1e-8)
    assert a.extra["restarts"] >= 4
    for s in a.crossing:
        assert a.crossing[s] == pytest.approx(b.crossing[s], rel=1e-5)
    assert a.max_gap_iter == pytest.approx(b.max_gap_iter, rel=1e-5)


# --- softmax PG vs NPG ------------------------------------------------------------------

def test_npg_is_fast_and_independent_of_num_states():
    small = npg_iterations(HardParams(H=6, num_states=regime_num_states(6, "pre-asymptotic")))
    big = npg_iterations(HardParams(H=6, num_states=regime_num_states(6, "theorem")))
    assert small.crossing == big.crossing
    assert (small.mean_gap_iter, small.max_gap_iter) == (big.mean_gap_iter, big.max_gap_iter)
    assert 4 <= big.mean_gap_iter <= 9 and 11 <= big.max_gap_iter <= 26  # theory.md §5
    pg = flow_crossing_times(HardParams(H=6, num_states=regime_num_states(6, "theorem")),
                             rtol=1e-5, atol=1e-7)
    assert pg.mean_gap_iter >= 1e3 * big.mean_gap_iter
    assert pg.mean_gap_iter == pytest.approx(2.5e15, rel=0.05)  # theory.md §5


def test_blow_up_in_theorem_regime_only():
    theorem = flow_crossing_times(
        HardParams(H=8, num_states=regime_num_states(8, "theorem")), rtol=1e-5, atol=1e-7)
    logs = theorem.primary_log10()  # s = 3..8
    inc = np.diff(logs)
    two_level = [logs[i] - logs[i - 2] for i in range(2, len(logs))]  # log t_s − log t_{s−2}
    assert all(b > a for a, b in zip(two_level, two_level[1:]))
    assert two_level[-1] > 2 * two_level[0]
    assert (inc > 0).all() and logs[-1] - logs[0] > 3
    pre = flow_crossing_times(
        HardParams(H=8, num_states=regime_num_states(8, "pre-asymptotic")),
        rtol=1e-5, atol=1e-7).primary_log10()
    assert pre[-1] - pre[0] < 0.3  # additive growth: t_8 < 2 t_3


# --- theory.md §5 numbers -----------------------------------------------------------------

@pytest.mark.slow
def test_reproduces_theory_md_h10():
    thm = flow_crossing_times(HardParams(H=10, num_states=1e12))
    expected = [16.65, 17.17, 17.58, 18.34, 19.49, 21.11, 22.75, 25.26]
    np.testing.assert_allclose(thm.primary_log10(), expected, atol=0.006)
    assert thm.mean_gap_iter == pytest.approx(3.7e17, rel=0.03)
    assert thm.max_gap_iter == pytest.approx(1.9e25, rel=0.03)
    pre = flow_crossing_times(HardParams(H=10, num_states=1e9)).primary_log10()
    assert pre[0] == pytest.approx(13.65, abs=0.006) and pre[-1] == pytest.approx(13.84,
                                                                                   abs=0.006)


@pytest.mark.slow
def test_unmodified_instance_is_slower_at_the_end():
    # theory.md §5 finding 5: Step 7's boosters change d_μ; t_10 = 7.9e26 without them.
    t10 = flow_crossing_times(HardParams(H=10, num_states=1e12, modified=False),
                              rtol=1e-5, atol=1e-7).crossing[10]
    assert math.log10(t10) == pytest.approx(math.log10(7.9e26), abs=0.01)


# --- study and plot ---------------------------------------------------------------------

def test_study_rows_and_plot(tmp_path):
    messages = []
    rows = hard_study(H_values=(6,), regimes=("theorem",), sweep_num_states=(1e8,),
                      validate=False, progress=messages.append)
    assert len(messages) == len(rows) == 2
    json.dumps(rows)  # plain Python values only
    reg = next(r for r in rows if r["group"] == "regimes")
    assert reg["H"] == 6 and reg["kappa"] == pytest.approx(50.0)
    assert len(reg["pg_log10_crossing"]) == 6 and reg["npg_mean_gap_iter"] <= 9
    assert reg["pg_max_gap_iter"] == pytest.approx(2.3e16, rel=0.03)  # theory.md §5
    cross = next(c for c in hard.crossing_rows(rows) if c["group"] == "regimes")
    assert [k for k in cross if k.startswith("s=")] == ["s=3", "s=4", "s=5", "s=6"]
    np.testing.assert_allclose([cross[f"s={s}"] for s in range(3, 7)],
                               reg["pg_log10_crossing"][2:], atol=5e-4)
    out = plot_hard(rows, tmp_path / "hard.png")
    assert out.exists() and out.stat().st_size > 10_000


def test_discrete_pg_records_match_definition():
    pr = make_problem(tiny_params(), TINY_SIZES)
    eta = 20 * pr.step_size
    res = discrete_pg_crossing_times(pr, iters=20_000, step_size=eta)
    # replay with the public step: the recorded t is the first t with V^{(t)}(S₁) ≥ τ₁
    t1 = res.crossing[1]
    assert t1 is not None and 0 < t1 < 20_000
    inv_w = jnp.asarray(pr.inv_w)

    def body(th, _):
        v = evaluate(softmax_policy(th, pr.mdp), pr.mdp)[0][pr.layout.s1]
        return softmax_pg_step_lumped(th, pr.mdp, inv_w, eta), v

    _, vals = jax.lax.scan(jax.jit(body), jnp.zeros(pr.mdp.r.shape), None, length=t1 + 1)
    vals = np.asarray(vals)
    assert vals[t1] >= pr.taus[0] > vals[:t1].max()
    assert res.mean_gap_iter is None or res.mean_gap_iter > t1
