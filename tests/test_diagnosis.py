"""Grasp outcomes and their classes (apeg_mjx.diagnosis) on the C backend's traced grasps."""

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from apeg_mjx.diagnosis import COLUMNS, FAILURE_CLASSES, SUCCESS_CLASSES, GraspDiagnosis, GraspTrace
from apeg_mjx.env import FAILURE, SUCCESS


def _traced_box_grasps(pad_friction: float):
    """The top candidate on 3 settled poses of an isolated 4 cm box, with the pads' friction
    set: (traces, outcomes, diagnosis)."""
    from apeg_mjx.assets.ur5e_robotiq import GripperConfig
    from apeg_mjx.env import EnvConfig
    from apeg_mjx.loop import ClosedLoop
    from apeg_mjx.scene_gen.scene import isolated_scenes
    from apeg_mjx.world import build_world

    scenes = isolated_scenes(("block_red",), 3)
    world = build_world(scenes[0], gripper=GripperConfig(pad_friction=pad_friction))
    # at the 2 ms reference step: the slip is under test (at c's 3 ms one of the three pinched
    # slippery boxes is squeezed into a diverging simulation, reset and counted as such)
    loop = ClosedLoop.build(world, scenes, EnvConfig(impl="c", sim_dt=0.002))
    env, n = loop.env, len(scenes)

    @jax.jit
    def run(keys):
        st = jax.vmap(env.reset_to)(keys, jnp.arange(n))
        prop = jax.vmap(loop.propose)(st, keys)
        best = jnp.argmax(jnp.where(prop.mask, prop.score, -1.0), -1)
        act = jax.vmap(loop.action)(prop, best)
        out = jax.vmap(env.step)(st, act)
        return st.data.qpos, act, prop.target, out.info["outcome"], out.info["grasped"]

    env.physics.qpos_trace = []
    q0, act, target, outcome, grasped = jax.device_get(
        run(jax.random.split(jax.random.PRNGKey(0), n)))
    _, ids, trace = env.physics.qpos_trace[0]  # the grasp's (the release follows)
    traces = [GraspTrace(q0[e], trace[list(ids).index(e)], act.pos[e], act.rot[e],
                         int(target[e]), int(grasped[e]), outcome[e] == SUCCESS)
              for e in range(n)]
    return traces, outcome, GraspDiagnosis(world, env.grasp_phase_steps(), env.cfg.lift_success)


@pytest.mark.slow
def test_a_held_box_is_a_success_aimed_at():
    traces, outcome, diag = _traced_box_grasps(1.0)
    assert np.all(outcome == SUCCESS)
    for t in traces:
        name, details = diag.classify(t)
        assert name == "aimed" and not details["not_pinched_at_end"]


def test_a_box_that_slips_out_of_the_pads_is_a_failure():
    """Slippery pads (friction 0.03): the closing pads squeeze the box up and out, so it rises
    more than 10 cm (the old rule, "the object that rose most", called that a success), but
    no pad holds it after the hold: a failure, classified as one."""
    traces, outcome, diag = _traced_box_grasps(0.03)
    z = diag.z_adr[0]
    rose = [np.nanmax(t.qpos[diag.close_end:, z] - t.start_qpos[z]) >= 0.1 for t in traces]
    assert sum(rose) >= 1
    assert np.all(outcome == FAILURE)
    for t in traces:
        assert diag.classify(t)[0] in FAILURE_CLASSES


@pytest.mark.slow
def test_breakdown_classes_add_up_to_the_evaluations_grasps(tmp_path, experiment_script):
    """grasp_failures.py on 2 small cases: every executed grasp gets one class, failures and
    successes add up, and (inside the script) the successes and grasps equal eval's own
    episode metrics of the same run."""
    from apeg_mjx.cases import CaseSetConfig, make_cases

    make_cases(tmp_path / "cases" / "moderate", CaseSetConfig("moderate", 2, seed=3, objects=6))
    script = experiment_script("grasp_failures")
    out = tmp_path / "out"
    assert script.main(["--levels", "moderate", "--methods", "joint_confidence", "fixed_view",
                        "--cases", str(tmp_path / "cases"), "--out", str(out)]) == 0
    res = json.loads((out / "grasp_failures.json").read_text())["moderate"]
    assert (out / "grasp_failures.md").read_text().count("| GSR |") == 1
    total = 0
    for m, c in res["counts"].items():
        assert set(c) == set(COLUMNS)
        assert c["executed"] == c["success"] + c["failure"]
        assert c["failure"] == sum(c[k] for k in FAILURE_CLASSES) + c["diverged"]
        assert c["success"] == sum(c[k] for k in SUCCESS_CLASSES)
        listed = [g for g in res["grasps"] if g["method"] == m]
        assert len(listed) == c["executed"] - c["diverged"]
        total += c["executed"] + c["infeasible"] + c["no_grasp"]
    assert total >= 2  # at least one cycle of each episode was counted


def test_grasp_variants_parses_variants_and_names_a_bad_one(experiment_script):
    parse = experiment_script("grasp_variants").parse_variant
    assert parse("base") == ("base", {}, {})
    assert parse("f20:gripper.force_limit=20,env.lift_seconds=0.5") == (
        "f20", {"force_limit": 20.0}, {"lift_seconds": 0.5})
    for bad, named in (("x:gripper.pad_friction", "gripper.pad_friction"),
                       ("x:hand.force=2", "hand.force"), ("x:gripper.force=2", "'force'")):
        with pytest.raises(SystemExit, match=named):
            parse(bad)


def test_step_sweep_agreement_counts_class_and_object_against_each_reference(experiment_script):
    """The step sweep's agreement by hand: an outcome agrees only where class and lifted object
    both equal the reference's; each backend is also compared with its own first row."""
    steps = experiment_script("grasp_steps")
    row = lambda impl, o, g: {"impl": impl, "dt": 0.002, "factor": 1.0, "jitter": 0.0,  # noqa: E731
                              "steps": 450, "outcome": o, "grasped": g, "grasps_per_s": 1.0}
    c2 = row("c", [0, 0, 1, 2], [3, 4, -1, -1])
    warp2 = row("warp", [0, 0, 1, 1], [3, 5, -1, -1])  # another object lifted; a class changed
    warp3 = row("warp", [0, 0, 1, 1], [3, 5, -1, -1])
    assert steps.outcome_agreement(warp2, c2) == 0.5
    assert steps.outcome_agreement(c2, c2) == 1.0
    table = steps.steps_table([c2, warp2, warp3], 4)
    cells = [list(col.cells) for col in table.columns]
    assert cells[5] == ["1.000", "0.500", "0.500"] and cells[6] == ["1.000", "1.000", "1.000"]


def test_grasp_steps_chunks_and_resume_give_the_all_at_once_outcomes(experiment_script):
    """grasp_steps' fixed grasps run a few at a time (the last chunk padded), stopped after the
    first chunk and continued from its partial result, equal the same grasps run at once."""
    from apeg_mjx.scene_gen.scene import isolated_scenes

    steps = experiment_script("grasp_steps")
    scenes = isolated_scenes(("block_red", "can_soda"), 3)
    world, case, act, _ = steps.fixed_grasps(scenes, 2)
    assert len(case) >= 5  # two chunks of 4, the second padded

    class Stop(Exception):
        pass

    saved = []

    def stop_after_first(part):
        saved.append(part)
        raise Stop

    with pytest.raises(Stop):
        steps.run_setting(world, scenes, case, act, "c", 0.002, 1.0, 1, chunk=4,
                          progress=stop_after_first)
    assert len(saved[0]["outcome"]) == 4
    resumed = steps.run_setting(world, scenes, case, act, "c", 0.002, 1.0, 1, chunk=4,
                                done=json.loads(json.dumps(saved[0])))
    whole = steps.run_setting(world, scenes, case, act, "c", 0.002, 1.0, 1)
    assert len(resumed["outcome"]) == len(case)
    assert resumed["outcome"] == whole["outcome"] and resumed["grasped"] == whole["grasped"]
    assert (np.asarray(whole["outcome"]) == SUCCESS).any()  # not all alike by construction


def test_grasp_steps_refuses_an_earlier_json_of_another_grasp_count(experiment_script, tmp_path):
    """An earlier --json is continued only where its rows and its unfinished setting hold as
    many fixed grasps as this run: a partial of 3 grasps out of 5 is refused for a run of 4."""
    steps = experiment_script("grasp_steps")
    f = tmp_path / "steps.json"
    part = {"key": {"impl": "jax", "setting": "0.002:1"}, "grasps": 5,
            "done": {"outcome": [0, 1, 0], "grasped": [3, -1, 3], "seconds": 1.0}}
    f.write_text(json.dumps({"rows": [], "partial": part}))
    assert steps.earlier_rows(str(f), 5) == ([], part)
    with pytest.raises(SystemExit, match=r"\[5\] grasps, this run 4"):
        steps.earlier_rows(str(f), 4)
    assert steps.earlier_rows(str(tmp_path / "none.json"), 4) == ([], None)


def test_critic_probes_against_hand_counts(experiment_script):
    """The headroom experiments' statistics: the within-start AUC counted by hand, the logistic
    fit recovering known weights, sideways moves perpendicular to the approach, and the grasp
    features counting points where the gripper's pads, fingers and palm go."""
    from types import SimpleNamespace

    fit = experiment_script("critic_fit")
    auc = fit.ranking_auc
    good = np.array([[True, False, True], [True, False, False]])
    valid = np.array([[True, True, True], [True, True, False]])
    # start 0: 3 > 2 wins, 1 < 2 loses; start 1: a tie counts half; start 1's third is masked.
    assert auc(np.array([[3.0, 2, 1], [5.0, 5, 9]]), good, valid) == (1 + 0 + 0.5) / 3
    # hard starts: start 0's confidence pick (candidate 0) failed, start 1's lifted; start 0's
    # rest ranked: candidate 1 lifts, 2 fails
    lab = {"valid": valid, "score": np.array([[0.9, 0.5, 0.1], [0.9, 0.1, 0.0]]),
           "lift": np.array([[False, True, False], [True, False, False]])}
    rows = np.arange(2)
    assert fit.hard_start_auc(np.array([[9.0, 1, 2], [0, 0, 0]]), lab, rows) == 0.0
    assert fit.hard_start_auc(np.array([[-9.0, 2, 1], [0, 0, 0]]), lab, rows) == 1.0
    # a share of the training starts' cases, whole cases, at least one
    train, case = np.arange(6), np.array([0, 0, 1, 1, 2, 2])
    part = fit.training_cases(train, case, 0.34, seed=0)
    assert len(part) == 2 and len(set(case[part])) == 1
    assert fit.training_cases(train, case, 1.0, seed=0).tolist() == train.tolist()
    assert len(set(case[fit.training_cases(train, case, 0.01, seed=0)])) == 1
    # another case set's starts (not scored) are fitted in every fold, never held out
    has = np.array([True, True, True, True, True, False])
    scored = np.array([True, True, True, True, False, False])
    fold = fit.set_folds(case, has, scored, folds=2)
    assert fold[4] == -2 and fold[5] == -1 and set(fold[:4]) == {0, 1}
    assert fold[0] == fold[1] and fold[2] == fold[3]  # by case
    rng = np.random.default_rng(0)
    X = rng.normal(size=(4000, 2))
    y = (rng.random(4000) < 1 / (1 + np.exp(-(X @ [1.5, -1.0] + 0.5)))).astype(float)
    _, w = fit.fit_logistic(X, y, l2=0.1)
    np.testing.assert_allclose(w, [1.5, -1.0, 0.5], atol=0.15)
    # an interaction (lifts where the two features share a sign): no linear ranking exists,
    # the hidden layer's fit finds it
    Xx = rng.normal(size=(2000, 2))
    yx = (Xx[:, 0] * Xx[:, 1] > 0).astype(float)
    new = rng.normal(size=(500, 2))
    truth = new[:, 0] * new[:, 1] > 0
    for model, lo, hi in ((fit.fit_logistic, 0.0, 0.6), (lambda a, b: fit.fit_mlp(a, b, 8),
                                                          0.95, 1.0)):
        pred = model(Xx, yx)[0](new)
        assert lo <= np.mean((pred > 0) == truth) <= hi
    rot = np.linalg.qr(rng.normal(size=(50, 3, 3)))[0]
    d = experiment_script("grasp_sensitivity").sideways(rot, rng)
    np.testing.assert_allclose(np.sum(d * rot[:, :, 2], -1), 0, atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(d, axis=-1), 1)
    # One top-down grasp (approach -z, closing y) of width 4 cm at the origin; the points:
    # between the pads, in a finger's path, at the palm (4 cm above), and far away.
    down = np.array([[1.0, 0, 0], [0, -1, 0], [0, 0, -1]])
    pts = np.array([[0, 0.01, 0], [0, 0.03, 0], [0, 0, 0.04], [0.3, 0, 0]])
    prop = SimpleNamespace(pos=np.zeros((1, 1, 3)), rot=down[None, None], centre=np.zeros((1, 3)),
                           width=np.array([[0.04]]), score=np.array([[0.7]]),
                           cloud=pts[None], cloud_mask=np.ones((1, 4), bool),
                           mask=np.ones((1, 1), bool))
    f = dict(zip(fit.FEATURES, fit.grasp_features(prop)[0, 0]))
    assert f["approach down"] == 1 and f["most confident"] == 1
    assert f["confidence"] == pytest.approx(0.7) and f["width"] == pytest.approx(0.04)
    for name in ("points between pads", "points in finger paths", "points at palm"):
        assert f[name] == pytest.approx(np.log1p(1)), name
    # Fitted on one set, scored on another (case numbers offset by 1000): a feature that
    # orders both sets' candidates ranks the other set perfectly; the confidence beside it.
    Xt = np.array([[[1.0], [0.0]], [[0.0], [1.0]], [[1.0], [0.0]], [[0.0], [1.0]]])
    lab_t = {"valid": np.ones((4, 2), bool), "lift": Xt[..., 0] > 0.5,
             "score": np.array([[0.2, 0.8], [0.9, 0.1], [0.1, 0.9], [0.4, 0.6]])}
    (other,) = fit.transfer(Xt, lab_t, np.array([0, 1, 1000, 1001]),
                            np.array([True, True, False, False]))
    assert other["starts"] == 2 and other["auc_lift"] == 1.0
    assert other["confidence_auc_lift"] == 0.5 and other["minus_confidence"][0] == 0.5
    # each set held out in turn, fitted on 1 then 2 of the others
    lab_t["target"] = lab_t["lift"]
    curve = fit.object_set_curve(np.concatenate([Xt, Xt[:2]]),
                                 {k: np.concatenate([v, v[:2]]) for k, v in lab_t.items()},
                                 np.array([0, 1, 1000, 1001, 2000, 2001]), "moderate")
    assert [(r["set"], r["sets_fitted"]) for r in curve] == [
        (0, 1), (0, 2), (1, 1), (1, 2), (2, 1), (2, 2)]
    assert all(r["auc_lift"] == 1.0 and r["starts"] == 2 for r in curve)
    # on the first set the fitted argmax lifts both starts' targets, the confidence pick none
    assert [r["first_grasp"]["target"][0] for r in curve if r["set"] == 0] == [1.0, 1.0]
    # the difference's interval resamples cases: where every case gains the same, it is that
    same = fit.auc_difference(Xt[..., 0], -Xt[..., 0], lab_t["lift"], lab_t["valid"],
                              np.arange(4))
    assert same == (1.0, 1.0, 1.0)
    d, low, high = fit.auc_difference(Xt[..., 0], lab_t["score"], lab_t["lift"],
                                      lab_t["valid"], np.array([0, 0, 1, 1]))
    assert d == 0.75 and 0.0 <= low <= d <= high <= 1.0  # the confidence orders 1 of 4
    # A record's outcomes reused for the same starts come back in execute_all's order; a
    # record of other starts (another candidate set) is refused.
    head = experiment_script("grasp_headroom")
    starts = SimpleNamespace(mask=np.array([[True, True, False], [False, True, True]]))
    record = {"grasps": {"state": [1, 0, 1, 0], "candidate": [2, 1, 1, 0],
                         "outcome": [3, 1, 0, 2], "target": [True, False, False, True]}}
    state, cand, outcome, target = head.recorded_outcomes("moderate", record, starts)
    assert state.tolist() == [0, 0, 1, 1] and cand.tolist() == [0, 1, 1, 2]
    assert outcome.tolist() == [2, 1, 0, 3] and target.tolist() == [True, False, False, True]
    starts.mask[0, 2] = True
    with pytest.raises(RuntimeError, match="differ from the headroom record's in 1 of 2"):
        head.recorded_outcomes("moderate", record, starts)
    # ... unless half the starts may differ (executed anew by the caller): the other's come back
    assert head.differing_starts("moderate", record, starts).tolist() == [True, False]
    state, cand, outcome, _ = head.recorded_outcomes("moderate", record, starts, tolerate=0.5)
    assert state.tolist() == [1, 1] and cand.tolist() == [1, 2] and outcome.tolist() == [0, 3]


def test_headroom_scores_a_value_pick_over_valid_candidates_only(experiment_script):
    """A critic's values as a pick: its argmax skips a masked candidate however high, and its
    rates, ranking and difference to the confidence pick are counted by hand."""
    from types import SimpleNamespace

    from apeg_mjx.env import FAILURE, SUCCESS

    head = experiment_script("grasp_headroom")
    prop = SimpleNamespace(mask=np.array([[True, True, True], [True, True, False]]),
                           score=np.array([[0.9, 0.5, 0.1], [0.8, 0.2, 0.0]]))
    state, cand = np.array([0, 0, 0, 1, 1]), np.array([0, 1, 2, 0, 1])
    outcome = np.array([FAILURE, SUCCESS, SUCCESS, SUCCESS, FAILURE])
    target = np.array([False, True, False, False, False])
    conf = np.array([0, 0])
    values = {"critic": np.array([[0.0, 5.0, 1.0], [3.0, 1.0, 99.0]])}
    res = head.score("moderate", np.array([0, 0]), np.array([0, 1]), prop, conf, conf,
                     prop.score, state, cand, outcome, target, values)
    assert res["rates"]["critic"]["target"] == 0.5 and res["rates"]["critic"]["lift"] == 1.0
    assert res["rates"]["confidence"]["target"] == 0.0
    assert res["rates"]["confidence"]["lift"] == 0.5
    assert res["ranking_auc"]["critic_lift"] == 1.0
    d = res["minus_confidence"]["critic"]
    assert d["TSR"][0] == pytest.approx(0.5) and d["GSR"][0] == pytest.approx(0.5)


def test_headroom_splits_a_later_decision_by_the_attempt_before_it(experiment_script):
    """``by_previous``: per outcome of the attempt before, the starts with candidates, their
    candidates' rates and the picks' and oracle's lift, counted by hand; a start without a
    candidate is left out of its group."""
    from apeg_mjx.env import INFEASIBLE

    head = experiment_script("grasp_headroom")
    previous = np.array([SUCCESS, FAILURE, FAILURE, SUCCESS])  # start 3: no candidate
    state, cand = np.array([0, 0, 1, 1, 1, 2]), np.array([0, 1, 0, 1, 2, 0])
    outcome = np.array([FAILURE, SUCCESS, SUCCESS, FAILURE, INFEASIBLE, FAILURE])
    target = np.array([False, False, True, False, False, False])
    pol, conf = np.array([1, 1, 0, 0]), np.array([0, 0, 0, 0])
    res = head.by_previous(previous, state, cand, outcome, target, pol, conf)
    assert set(res) == {"S", "F"}
    s, f = res["S"], res["F"]
    assert (s["starts"], s["candidates"], s["target"], s["lift"]) == (1, 2, 0.0, 0.5)
    assert (s["policy_lift"], s["confidence_lift"], s["oracle_lift"]) == (1.0, 0.0, 1.0)
    assert (f["starts"], f["candidates"]) == (2, 4)
    assert (f["target"], f["lift"], f["infeasible"]) == (0.25, 0.25, 0.25)
    assert (f["policy_lift"], f["confidence_lift"], f["oracle_lift"]) == (0.0, 0.5, 0.5)


def test_headroom_scores_each_group_of_starts_alone(experiment_script):
    """``score_groups``: a group's figures are those of its starts alone (rates and ranking
    counted by hand), a group of every start is the whole record's ``score``, and the state
    indices are renumbered within the group."""
    from typing import NamedTuple

    head = experiment_script("grasp_headroom")

    class Prop(NamedTuple):
        mask: np.ndarray
        score: np.ndarray

    prop = Prop(np.array([[1, 1, 0], [1, 1, 1], [1, 0, 0]], bool),
                np.array([[0.9, 0.5, 0.0], [0.8, 0.9, 0.1], [0.7, 0.0, 0.0]]))
    state, cand = np.array([0, 0, 1, 1, 1, 2]), np.array([0, 1, 0, 1, 2, 0])
    outcome = np.array([FAILURE, SUCCESS, SUCCESS, FAILURE, FAILURE, FAILURE])
    target = np.array([False, False, True, False, False, False])
    pol, conf = np.array([1, 0, 0]), np.array([0, 1, 0])
    logits = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.5], [0.0, 0.0, 0.0]])
    rnd, case = np.zeros(3, int), np.arange(3)
    args = (rnd, case, prop, pol, conf, logits, state, cand, outcome, target)
    res = head.score_groups({"a": [0, 2], "b": [1], "all": [0, 1, 2], "none": []}, "moderate",
                            *args)
    assert set(res) == {"a", "b", "all"}
    a, b = res["a"], res["b"]
    assert (a["starts"], a["candidates"], b["starts"], b["candidates"]) == (2, 3, 1, 3)
    assert a["rates"]["policy"]["lift"] == 0.5 and a["rates"]["confidence"]["lift"] == 0.0
    assert a["rates"]["oracle"]["lift"] == 0.5 and a["rates"]["oracle"]["target"] == 0.0
    assert b["rates"]["policy"]["target"] == 1.0 and b["rates"]["confidence"]["lift"] == 0.0
    # start 0: the lifting candidate 1 above the failing 0 by the policy, below by the score;
    # start 1: the lifting 0 above both failing ones by the policy, above one by the score
    assert a["ranking_auc"]["policy_lift"] == 1.0 and a["ranking_auc"]["confidence_lift"] == 0.0
    assert b["ranking_auc"]["policy_lift"] == 1.0 and b["ranking_auc"]["confidence_lift"] == 0.5
    whole = head.score("moderate", *args)
    assert res["all"]["rates"] == whole["rates"]
    assert res["all"]["ranking_auc"] == whole["ranking_auc"]


def test_headroom_ranks_the_rest_of_a_start_by_whether_its_pick_lifted(experiment_script):
    """``ranking_after_pick``: the picked candidate left out, the rest of each start ranked
    per value, over the starts whose pick lifted and those whose pick failed (by hand)."""
    head = experiment_script("grasp_headroom")
    valid = np.array([[1, 1, 0], [1, 1, 1], [1, 0, 0]], bool)
    state, cand = np.array([0, 0, 1, 1, 1, 2]), np.array([0, 1, 0, 1, 2, 0])
    outcome = np.array([FAILURE, SUCCESS, SUCCESS, FAILURE, FAILURE, FAILURE])
    pick = np.array([1, 1, 0])  # start 0's pick lifted; starts 1 and 2 picked a failing one
    good = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.5], [0.0, 0.0, 0.0]])
    bad = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, 0.0, 0.0]])
    res = head.ranking_after_pick(pick, state, cand, outcome, valid, {"good": good, "bad": bad})
    lifted, failed = res["pick lifted"], res["pick failed"]
    assert (lifted["starts"], lifted["candidates"], lifted["lift"]) == (1, 1, 0.0)
    assert np.isnan(lifted["auc_good"])  # one other candidate: no pair to rank
    # start 1's rest: candidate 0 lifts, 2 fails; start 2 has no other candidate
    assert (failed["starts"], failed["candidates"], failed["lift"]) == (2, 2, 0.5)
    assert (failed["auc_good"], failed["auc_bad"]) == (1.0, 0.0)


def test_attempts_counts_each_attempt_and_the_first_difference_by_hand(tmp_path, experiment_script):
    from apeg_mjx.metrics import EPISODE_FIELDS, write_episodes

    attempts = experiment_script("attempts")
    # two starts (round 0, cases 0 and 1) run by both methods, and one run only by apeg
    seqs = {("apeg", 0): "FT", ("joint_confidence", 0): "ST",  # differ at 1: baseline better
            ("apeg", 1): "T", ("joint_confidence", 1): "T",  # never differ
            ("apeg", 2): "IF"}
    rows = [{"level": "moderate", "round": 0, "case": c, "method": m, "outcomes": s}
            for (m, c), s in seqs.items()]
    rates = attempts.by_attempt(rows)
    assert [r["episodes"] for r in rates["apeg"]] == [3, 2]
    assert rates["apeg"][0]["T"] == pytest.approx(1 / 3)
    assert rates["apeg"][1]["T"] == rates["apeg"][1]["F"] == 0.5
    assert rates["joint_confidence"][0]["S"] == 0.5
    div = attempts.first_divergence(rows, "apeg", "joint_confidence")
    assert div == {"pairs": 2, "same": 1, "at": {1: {"method": 0, "baseline": 1, "even": 0}}}
    # the headroom's starts 0-2 are (round 0, cases 0-2); start 0's candidates 0 (failed) and
    # 1 (lifted the target); the policy picked 0, the confidence 1; start 1 both picked 0
    # (target); start 2 has no candidate recorded (the episode's first attempt: I)
    hr = {"grasps": {"state": [0, 0, 1], "candidate": [0, 1, 0], "outcome": [FAILURE, SUCCESS,
                                                                        SUCCESS],
                     "target": [False, True, True], "round": [0, 0, 0], "case": [0, 1, 2],
                     "policy": [0, 0, 0], "confidence": [1, 0, 0]}}
    vs = attempts.first_vs_headroom(rows, hr)
    assert vs["apeg"] == {"starts": 3, "agree": 2, "episode": {"F": 1, "T": 1, "I": 1},
                          "headroom": {"F": 1, "T": 1, "N": 1}}
    assert vs["joint_confidence"]["agree"] == 1  # "S" in the episode, the recorded pick: "T"
    # through the file, as eval writes it (all of eval's columns)
    full = [{k: r.get(k, 0) for k in EPISODE_FIELDS} for r in rows]
    write_episodes(tmp_path / "episodes.csv", full)
    attempts.main(["--episodes", str(tmp_path / "episodes.csv"),
                   "--json", str(tmp_path / "a.json")])
    saved = json.loads((tmp_path / "a.json").read_text())
    assert saved["first_divergence"]["same"] == 1
