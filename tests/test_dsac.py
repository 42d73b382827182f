"""Discrete SAC: losses against numpy, masking, target entropy, and a synthetic bandit."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from apeg_mjx.dsac import losses
from apeg_mjx.dsac.agent import OBS_KEYS


def _np_log_softmax(x, m):
    x = np.where(m, x, -np.inf)
    z = x - x[m].max()
    return z - np.log(np.exp(z[m]).sum())


def test_losses_match_numpy_reference():
    rng = np.random.default_rng(0)
    B, K, alpha, gamma = 5, 7, 0.3, 0.9
    mask = rng.random((B, K)) < 0.8
    mask[:, 0] = True
    logits, nlogits, q1, q2, tq1, tq2 = (rng.normal(size=(B, K)) for _ in range(6))
    action = np.array([0, 0, 0, 0, 0])
    reward, done = rng.normal(size=B), (rng.random(B) < 0.3).astype(float)
    v, c, a, t = [], 0.0, [], []
    for b in range(B):
        m = mask[b]
        lp_n = _np_log_softmax(nlogits[b], m)
        v.append(sum(np.exp(lp_n[k]) * (min(tq1[b, k], tq2[b, k]) - alpha * lp_n[k])
                     for k in range(K) if m[k]))
        lp = _np_log_softmax(logits[b], m)
        a.append(sum(np.exp(lp[k]) * (alpha * lp[k] - min(q1[b, k], q2[b, k]))
                     for k in range(K) if m[k]))
        h = -0.98 * np.log(1.0 / m.sum())
        t.append(sum(np.exp(lp[k]) * (-np.log(alpha) * (lp[k] + h)) for k in range(K) if m[k]))
    v = np.array(v)
    y = reward + gamma * (1 - done) * v
    c = np.mean((q1[:, 0] - y) ** 2) + np.mean((q2[:, 0] - y) ** 2)
    j = lambda x: jnp.asarray(x, jnp.float32)  # noqa: E731
    jm = jnp.asarray(mask)
    ours_v = losses.soft_value(j(nlogits), j(tq1), j(tq2), jm, alpha)
    np.testing.assert_allclose(ours_v, v, rtol=1e-5)
    np.testing.assert_allclose(losses.critic_loss(j(q1), j(q2), jnp.asarray(action), j(reward),
                                                  j(done), ours_v, gamma), c, rtol=1e-5)
    # every candidate's outcome known: the ones not taken (action 0) add their own mean
    # squared error to r + gamma (1 - done) V(s), loop-summed here
    r_all, d_all = rng.normal(size=(B, K)), (rng.random((B, K)) < 0.3).astype(float)
    v_now = rng.normal(size=B)
    err = [(q1[b, k] - y_k) ** 2 + (q2[b, k] - y_k) ** 2
           for b in range(B) for k in range(1, K) if mask[b, k]
           for y_k in [r_all[b, k] + gamma * (1 - d_all[b, k]) * v_now[b]]]
    np.testing.assert_allclose(
        losses.critic_loss(j(q1), j(q2), jnp.asarray(action), j(reward), j(done), ours_v, gamma,
                           (j(r_all), j(d_all), j(v_now), jm)), c + np.mean(err), rtol=1e-5)
    np.testing.assert_allclose(losses.actor_loss(j(logits), j(q1), j(q2), jm, alpha),
                               np.mean(a), rtol=1e-5)
    np.testing.assert_allclose(losses.temperature_loss(jnp.log(alpha), j(logits), jm),
                               np.mean(t), rtol=1e-5)
    # regularised toward a prior pi_0: each log pi(a) becomes log pi(a) - log(K pi_0(a))
    prior = rng.normal(size=(B, K))
    v_p, a_p = [], []
    for b in range(B):
        m = mask[b]
        r = _np_log_softmax(prior[b], m) + np.log(m.sum())
        lp_n, lp = _np_log_softmax(nlogits[b], m), _np_log_softmax(logits[b], m)
        v_p.append(sum(np.exp(lp_n[k]) * (min(tq1[b, k], tq2[b, k]) - alpha * (lp_n[k] - r[k]))
                       for k in range(K) if m[k]))
        a_p.append(sum(np.exp(lp[k]) * (alpha * (lp[k] - r[k]) - min(q1[b, k], q2[b, k]))
                       for k in range(K) if m[k]))
    np.testing.assert_allclose(losses.soft_value(j(nlogits), j(tq1), j(tq2), jm, alpha, j(prior)),
                               v_p, rtol=1e-5)
    np.testing.assert_allclose(losses.actor_loss(j(logits), j(q1), j(q2), jm, alpha, j(prior)),
                               np.mean(a_p), rtol=1e-5)


def test_ranking_term_against_numpy_and_its_gradient_orders_a_state():
    """``ranking_loss`` against a loop over states and pairs (a state without a lifting and a
    non-lifting real candidate counts nowhere); ``critic_loss`` with ``rank_weight`` adds it
    for both critics, the taken candidate labelled by its own reward; descending it alone
    puts every lifting candidate's value above every other one of its state."""
    rng = np.random.default_rng(3)
    B, K = 6, 5
    q1, q2 = rng.normal(size=(B, K)) * 3, rng.normal(size=(B, K)) * 3
    mask = rng.random((B, K)) < 0.8
    mask[:, :2] = True
    r_all = np.where(rng.random((B, K)) < 0.4, 10.0, -1.0)
    r_all[0] = -1.0  # no lifting candidate: no pair
    action = rng.integers(0, 2, B)
    reward = np.where(rng.random(B) < 0.5, 10.0, -1.0)
    lifted = r_all > 0
    lifted[np.arange(B), action] = reward > 0

    def np_rank(q):
        per = []
        for b in range(B):
            terms = [np.log1p(np.exp(q[b, k] - q[b, j])) for j in range(K) for k in range(K)
                     if mask[b, j] and mask[b, k] and lifted[b, j] and not lifted[b, k]]
            if terms:
                per.append(np.mean(terms))
        return np.mean(per) if per else 0.0

    j = lambda x: jnp.asarray(x, jnp.float32)  # noqa: E731
    jm, jl = jnp.asarray(mask), jnp.asarray(lifted)
    np.testing.assert_allclose(losses.ranking_loss(j(q1), jl, jm), np_rank(q1), rtol=1e-5)
    assert float(losses.ranking_loss(j(q1), jnp.zeros_like(jl), jm)) == 0.0
    args = (j(q1), j(q2), jnp.asarray(action), j(reward), jnp.zeros(B), jnp.zeros(B), 0.9,
            (j(r_all), jnp.zeros((B, K)), jnp.zeros(B), jm))
    np.testing.assert_allclose(losses.critic_loss(*args, rank_weight=2.5),
                               losses.critic_loss(*args) + 2.5 * (np_rank(q1) + np_rank(q2)),
                               rtol=1e-5)
    q = j(q1)
    for _ in range(300):
        q = q - 1.0 * jax.grad(losses.ranking_loss)(q, jl, jm)
    q = np.asarray(q)
    for b in range(B):
        up, down = q[b][mask[b] & lifted[b]], q[b][mask[b] & ~lifted[b]]
        if len(up) and len(down):
            assert up.min() > down.max(), (b, up, down)


def test_rank_weight_needs_every_candidates_outcome():
    from apeg_mjx.dsac.agent import DSACConfig
    from apeg_mjx.trainer import TrainConfig, Trainer

    with pytest.raises(ValueError, match="rank_weight=1.0 .*--all-candidates"):
        Trainer(TrainConfig(), DSACConfig(rank_weight=1.0))
    with pytest.raises(ValueError, match="DSACConfig.rank_weight"):
        DSACConfig(rank_weight=-1.0)


def test_temperature_holds_the_policys_kl_to_the_prior():
    """d loss / d log_alpha = (1 - ratio) log K - KL(pi || pi_0), the KL summed in numpy: at the
    prior itself alpha falls (the policy may leave it), far from it alpha rises. A plain entropy
    target (the uniform prior's rule) beside a prior sharper than the target raises alpha at the
    prior too, so nothing but the prior is its fixed point."""
    rng = np.random.default_rng(3)
    B, K, ratio = 5, 7, 0.8
    mask = np.asarray(rng.random((B, K)) < 0.8)
    mask[:, :2] = True
    j = lambda x: jnp.asarray(x, jnp.float32)  # noqa: E731
    jm = jnp.asarray(mask)
    prior = 10.0 * rng.random((B, K))  # sharp: the prior's entropy below ratio log K
    grad = jax.grad(losses.temperature_loss)
    for logits in (prior, rng.normal(size=(B, K)), 30.0 * rng.normal(size=(B, K))):
        kl = []
        for b in range(B):
            m = mask[b]
            lp, lp0 = _np_log_softmax(logits[b], m), _np_log_softmax(prior[b], m)
            kl.append(sum(np.exp(lp[k]) * (lp[k] - lp0[k]) for k in range(K) if m[k]))
        kl = np.array(kl)
        np.testing.assert_allclose(losses.kl_to_prior(j(logits), jm, j(prior)), kl, atol=1e-5)
        expect = np.mean((1 - ratio) * np.log(mask.sum(1)) - kl)
        np.testing.assert_allclose(grad(j(np.log(0.3)), j(logits), jm, ratio, j(prior)), expect,
                                   rtol=1e-4, atol=1e-6)
    assert float(grad(j(0.0), j(prior), jm, ratio, j(prior))) > 0  # at the prior: alpha falls
    far = 30.0 * rng.normal(size=(B, K))
    assert float(grad(j(0.0), j(far), jm, ratio, j(prior))) < 0  # far from it: alpha rises
    h_prior = float(jnp.mean(losses.entropy(j(prior), jm)))
    assert h_prior < ratio * float(np.mean(np.log(mask.sum(1))))
    assert float(grad(j(0.0), j(prior), jm, ratio)) < 0  # entropy target: alpha rises at the prior


def test_actor_optimum_is_the_prior_times_exp_q_over_alpha():
    """The actor loss is stationary at pi ~ pi_0 exp(Q / alpha): with a critic that cannot tell
    candidates apart (equal Q) that is the prior itself, not the uniform policy; without a prior
    it is softmax(Q / alpha), the paper's."""
    rng = np.random.default_rng(1)
    B, K, alpha = 4, 6, 0.2
    mask = jnp.asarray(rng.random((B, K)) < 0.8).at[:, :2].set(True)
    q = jnp.asarray(rng.normal(size=(B, K)), jnp.float32)
    prior = jnp.asarray(3.0 * rng.random((B, K)), jnp.float32)
    for prior_logits, flat_q in ((prior, False), (prior, True), (None, False)):
        qq = jnp.zeros_like(q) if flat_q else q
        best = (0.0 if prior_logits is None else prior_logits) + qq / alpha
        grad = jax.grad(losses.actor_loss)(best, qq, qq, mask, alpha, prior_logits)
        np.testing.assert_allclose(jnp.where(mask, grad, 0.0), 0.0, atol=1e-6)
        off = jax.grad(losses.actor_loss)(jnp.zeros_like(q) + 0.5 * qq, qq, qq, mask, alpha,
                                          prior_logits)
        assert float(jnp.max(jnp.abs(jnp.where(mask, off, 0.0)))) > 1e-3  # not stationary


def test_masked_action_gets_no_probability():
    logits = jnp.array([[5.0, 50.0, 1.0, -2.0]])
    mask = jnp.array([[True, False, True, False]])
    p = jnp.exp(losses.masked_log_softmax(logits, mask))
    assert float(p[0, 1]) == 0.0 and float(p[0, 3]) == 0.0
    np.testing.assert_allclose(float(p.sum()), 1.0, rtol=1e-6)
    assert np.isfinite(float(losses.entropy(logits, mask)[0]))


def test_target_entropy_value():
    np.testing.assert_allclose(float(losses.target_entropy(40)), 0.98 * np.log(40), rtol=1e-6)
    np.testing.assert_allclose(float(losses.target_entropy(1)), 0.0, atol=1e-7)
    np.testing.assert_allclose(float(losses.target_entropy(40, 0.5)), 0.5 * np.log(40), rtol=1e-6)


def _bandit_batch(rng, B, K, canonical):
    """States of K grasps on a line; grasp k succeeds with probability rising with its x, while
    the generator's confidence falls with x: the confidence pick is the worst grasp."""
    from apeg_mjx.dsac.networks import grasp_as_points

    r1, r2 = jax.random.split(rng)
    x = jax.random.uniform(r1, (B, K), minval=-0.05, maxval=0.05)
    pos = jnp.stack([x, jnp.zeros_like(x), jnp.zeros_like(x)], -1)
    rot = jnp.broadcast_to(jnp.eye(3), (B, K, 3, 3))
    width = jnp.full((B, K), 0.04)
    pts = jax.vmap(lambda p, r, w: grasp_as_points(p, r, w, canonical))(pos, rot, width)
    cloud = jax.random.normal(r2, (B, 32, 3)) * 0.03
    obs = {"cloud": cloud, "cloud_mask": jnp.ones((B, 32), bool), "grasp_pts": pts,
           "grasp_feat": jnp.stack([width, 0.5 - 4.0 * x], -1),
           "mask": jnp.ones((B, K), bool)}
    return obs, jnp.clip(0.5 + 9.0 * x, 0.02, 0.98)


def test_untrained_actor_is_the_confidence_pick():
    """With the confidence prior, a fresh actor's logits are w * confidence exactly (its
    learned residual starts at zero), so its argmax is the most confident candidate."""
    from apeg_mjx.dsac.agent import DSAC, DSACConfig
    from apeg_mjx.dsac.networks import canonical_grasp_points

    obs, _ = _bandit_batch(jax.random.PRNGKey(3), 16, 6, jnp.asarray(canonical_grasp_points()))
    obs["mask"] = obs["mask"].at[:, 0].set(False)
    example = [obs[k][0] for k in OBS_KEYS]
    agent = DSAC(DSACConfig(confidence_prior=7.0))
    actor = jax.jit(agent.actor_net.init)(jax.random.PRNGKey(0), *example)
    logits, greedy = jax.jit(lambda a, o: (agent.logits(a, o), agent.greedy(a, o)))(actor, obs)
    np.testing.assert_allclose(logits, 7.0 * obs["grasp_feat"][..., -1], rtol=1e-6, atol=1e-6)
    np.testing.assert_array_equal(greedy, agent.most_confident(obs))
    assert not bool(jnp.any(greedy == 0))  # the masked candidate


def test_temperature_steps_by_its_own_rate_toward_the_kl_budget():
    """Adam's first step moves log alpha by its learning rate against the gradient's sign: a
    fresh actor is the prior (KL 0), so alpha falls by ``alpha_learning_rate`` where the budget
    (1 - ratio) log K is positive and rises by it where the budget is 0 (ratio 1)."""
    from apeg_mjx.dsac.agent import DSAC, DSACConfig
    from apeg_mjx.dsac.networks import canonical_grasp_points

    obs, p = _bandit_batch(jax.random.PRNGKey(5), 32, 6, jnp.asarray(canonical_grasp_points()))
    batch = {"obs": obs, "next_obs": obs, "action": jnp.zeros(32, jnp.int32),
             "reward": jnp.where(p[:, 0] > 0.5, 10.0, -1.0), "done": jnp.ones(32)}
    for ratio, sign in ((0.5, -1.0), (1.0, 1.0)):
        agent = DSAC(DSACConfig(encoder=False, feature_path=10.0, target_entropy_ratio=ratio,
                                alpha_learning_rate=0.01))
        st = agent.init(jax.random.PRNGKey(0), jax.tree_util.tree_map(lambda x: x[0], obs))
        new, info = jax.jit(agent.update)(st, batch)
        np.testing.assert_allclose(float(new.log_alpha - st.log_alpha), sign * 0.01, rtol=0.01)
        assert 0.0 <= float(info["kl_prior"]) < 0.05  # one actor step from the prior


@pytest.mark.slow
def test_policy_learns_the_best_candidate_of_a_bandit():
    """The policy finds the best grasp where the generator's confidence points at the worst one
    (so the confidence prior's head start must be unlearned). That policy is about 3 nats from
    the prior, further than the default KL budget, so the temperature gets its widest one
    (ratio 0: log K)."""
    from apeg_mjx.dsac.agent import DSAC, DSACConfig
    from apeg_mjx.dsac.networks import canonical_grasp_points

    B, K = 64, 6
    canonical = jnp.asarray(canonical_grasp_points())
    agent = DSAC(DSACConfig(gamma=0.0, learning_rate=1e-3, target_entropy_ratio=0.0))
    rng = jax.random.PRNGKey(0)
    obs, _ = _bandit_batch(rng, 1, K, canonical)
    st = agent.init(rng, jax.tree_util.tree_map(lambda x: x[0], obs))

    @jax.jit
    def train_step(st, rng):
        r1, r2, r3 = jax.random.split(rng, 3)
        obs, p = _bandit_batch(r1, B, K, canonical)
        a = agent.act(st, obs, r2)
        success = jax.random.uniform(r3, (B,)) < p[jnp.arange(B), a]
        batch = {"obs": obs, "next_obs": obs, "action": a,
                 "reward": jnp.where(success, 10.0, -1.0), "done": jnp.ones(B)}
        return agent.update(st, batch)

    for k in range(160):  # the greedy pick is the best one after 160 (CPU, seed 0)
        st, info = train_step(st, jax.random.fold_in(rng, k))
    assert np.isfinite(float(info["critic_loss"]))
    test_obs, p = _bandit_batch(jax.random.PRNGKey(99), 256, K, canonical)
    a = agent.act(st, test_obs, jax.random.PRNGKey(1), greedy=True)
    best = jnp.argmax(p, -1)
    hit = float(jnp.mean(a == best))
    mean_p = float(jnp.mean(p[jnp.arange(256), a]))
    assert hit > 0.6, (hit, mean_p)  # chance is 1/6
    assert mean_p > float(jnp.mean(p)) + 0.2


def test_prior_free_parameters_act_as_the_network_without_prior():
    """An actor file trained before the confidence prior (prior weight 0 added to it, as to the
    policy shipped before) gives the logits of the prior-free network with the same arrays:
    the prior adds one parameter and renames nothing."""
    from apeg_mjx.dsac.agent import DSAC
    from apeg_mjx.dsac.networks import GraspNet, canonical_grasp_points
    from apeg_mjx.protocol import DEFAULT_POLICY, load_policy

    obs, _ = _bandit_batch(jax.random.PRNGKey(5), 1, 6, jnp.asarray(canonical_grasp_points()))
    one = [obs[k][0] for k in OBS_KEYS]
    shipped = load_policy(str(DEFAULT_POLICY), DSAC().actor_template())
    # a network that also sees the grasp geometry (8 grasp scalars) is not this file's
    with pytest.raises(ValueError, match=r"Dense_0.*needs float32\[\d+, 128\]"):
        load_policy(str(DEFAULT_POLICY), DSAC().actor_template(8))
    without = {"params": {k: v for k, v in shipped["params"].items() if k != "confidence_prior"}}
    old_file = {"params": {**without["params"], "confidence_prior": jnp.float32(0.0)}}
    np.testing.assert_allclose(GraspNet(confidence_prior=3.0).apply(old_file, *one),
                               GraspNet().apply(without, *one), rtol=1e-5, atol=1e-6)


def test_feature_path_starts_at_the_prior_and_learns_a_linear_ranking():
    """``standardise_features`` against numpy on masked states; a network with the feature
    path starts as the confidence pick (with or without the encoder); without the encoder its
    output does not depend on the cloud, and fitted by cross-entropy it learns the bandit whose
    confidence points at the worst grasp."""
    import optax

    from apeg_mjx.dsac.networks import GraspNet, canonical_grasp_points, standardise_features

    rng = np.random.default_rng(1)
    feat, mask = rng.normal(size=(7, 3)) * [0.01, 3.0, 1.0], rng.random(7) < 0.7
    mask[:2] = True
    valid = feat[mask]
    want = np.where(mask[:, None], (feat - valid.mean(0)) / (valid.std(0) + 1e-3), 0.0)
    np.testing.assert_allclose(standardise_features(jnp.asarray(feat), jnp.asarray(mask)), want,
                               rtol=1e-4, atol=1e-5)

    B, K = 32, 6
    canonical = jnp.asarray(canonical_grasp_points())
    obs, p = _bandit_batch(jax.random.PRNGKey(4), B, K, canonical)
    inputs = [obs[k] for k in OBS_KEYS]
    conf = obs["grasp_feat"][..., -1]
    for encoder in (True, False):
        net = GraspNet(confidence_prior=7.0, feature_path=10.0, encoder=encoder)
        params = net.init(jax.random.PRNGKey(0), *(x[0] for x in inputs))
        out = jax.vmap(lambda *x: net.apply(params, *x))(*inputs)
        np.testing.assert_allclose(out, 7.0 * conf, rtol=1e-5, atol=1e-5)
    apply = jax.vmap(lambda prm, *x: net.apply(prm, *x), in_axes=(None, 0, 0, 0, 0, 0))
    moved = [inputs[0] + 0.05] + inputs[1:]
    opt = optax.adam(1e-2)

    @jax.jit
    def step(prm, s, rng):
        o, q = _bandit_batch(rng, B, K, canonical)
        x = [o[k] for k in OBS_KEYS]
        y = (jax.random.uniform(rng, q.shape) < q).astype(jnp.float32)
        loss = lambda prm: jnp.mean(optax.sigmoid_binary_cross_entropy(apply(prm, *x), y))  # noqa: E731
        upd, s = opt.update(jax.grad(loss)(prm), s, prm)
        return optax.apply_updates(prm, upd), s

    s = opt.init(params)
    for k in range(200):
        params, s = step(params, s, jax.random.PRNGKey(100 + k))
    np.testing.assert_allclose(apply(params, *inputs), apply(params, *moved), rtol=1e-6)
    test_obs, p = _bandit_batch(jax.random.PRNGKey(99), 256, K, canonical)
    x = [test_obs[k] for k in OBS_KEYS]
    pick = jnp.argmax(apply(params, *x), -1)
    assert float(jnp.mean(pick == jnp.argmax(p, -1))) > 0.9  # the confidence pick: ~0


def test_grasp_shape_of_a_bar_grasped_across_and_along():
    """``grasp_shape`` against hand-counted values: a bar 20 cm long along x, 4 cm across y,
    2 cm high (top at z = 0.01); two top-down grasps, one closing across the bar at its middle,
    one closing along it 5 cm off centre and 1 cm lower (the spread along x of points uniform
    on 20 cm is about 0.2 / sqrt(12)). Points outside the region change nothing."""
    from apeg_mjx.dsac.networks import SHAPE_FEATURES, grasp_shape

    x, y = np.meshgrid(np.linspace(-0.1, 0.1, 41), np.linspace(-0.02, 0.02, 5))
    bar = np.stack([x.ravel(), y.ravel(), np.full(x.size, 0.01)], -1)
    bar = np.concatenate([bar, bar - [0, 0, 0.02]])
    far = np.array([[0.5, 0.5, 0.3], [-0.4, 0.2, 0.2]])  # another object's points, higher
    points = np.concatenate([bar, far])
    region = np.arange(len(points)) < len(bar)
    down = np.array([[1.0, 0, 0], [0, -1, 0], [0, 0, -1]])  # columns: x, closing y, approach z
    along = np.array([[0.0, 1, 0], [-1, 0, 0], [0, 0, -1]])
    g = np.asarray(grasp_shape(jnp.asarray([[0, 0, 0.01], [0.05, 0, 0]], jnp.float32),
                               jnp.asarray(np.stack([down, along]), jnp.float32),
                               jnp.asarray(points, jnp.float32), jnp.asarray(region)))
    assert g.shape == (2, len(SHAPE_FEATURES))
    np.testing.assert_allclose(g[:, 0], [0, 1], atol=1e-5)  # closing along the long axis
    np.testing.assert_allclose(g[:, 1], [0, 0.05 / np.std(bar[:, 0])], atol=1e-4)
    np.testing.assert_allclose(g[:, 2], [1, 1], atol=1e-5)  # approach along the thin axis (z)
    np.testing.assert_allclose(g[:, 3], [0, 0.01], atol=1e-6)  # pinch below the top
    # an empty region: finite values, not NaN
    empty = grasp_shape(jnp.zeros((1, 3)), jnp.eye(3)[None], jnp.asarray(points, jnp.float32),
                        jnp.zeros(len(points), bool))
    assert np.all(np.isfinite(np.asarray(empty)))
