"""The generalist: its chain against Pinocchio, its batches of the vector env (finger_rl.tasks.fleet)
against the single env, the demonstrator, the policy's inputs and interface, the robustness
table, a tiny training run."""

import json
import math

import numpy as np
import pinocchio as pin
import pytest
import torch
from helpers import TINY_GENERALIST

import finger_rl
from finger_rl.agents import generalist as gen
from finger_rl.agents.generalist_step import EpisodeMemory, act, reference_features
from finger_rl.control.controllers import ComputedTorqueController
from finger_rl.control.demonstrator import (
    Demonstrator,
    finger_models,
    nominal_reference,
    stream_weights,
    warped_reference,
)
from finger_rl.errors import ActionError, CheckpointError, ConfigError, FingerRLError, SelectorError
from finger_rl.eval import robustness as rb
from finger_rl.learn import imitation as im
from finger_rl.model import finger as fg
from finger_rl.sim import dynamics as dy
from finger_rl.sim.batched import available_cores
from finger_rl.sim.chain import ChainBatch
from finger_rl.tasks import fleet
from finger_rl.tasks import trajectory as tr
from finger_rl.tasks.env import FingerTrajectoryEnv

torch.set_num_threads(1)
PHYS = fg.PASSIVE_PRESETS["physiological"]


def _patched(scale, mass, inertia, damping, stiffness):
    """A Pinocchio finger with per-phalanx mass/inertia factors, on a copy of the cached model."""
    d = dy.FingerDynamics(fg.PAPER_FINGER.at_scale(scale), damping=damping, stiffness=stiffness)
    m = pin.Model(d.model)
    for j in range(1, 4):
        y = m.inertias[j]
        m.inertias[j] = pin.Inertia(y.mass * mass[j - 1], y.lever, y.inertia * inertia[j - 1])
    d.set_model(m)
    return d


def test_chain_matches_pinocchio_with_mismatch_and_passive_torque():
    rng = np.random.default_rng(1)
    n = 4
    sc, f, g = rng.uniform(0.9, 1.25, n), rng.uniform(0.75, 1.25, (n, 3)), rng.uniform(0.75, 1.25, (n, 3))
    b = rng.uniform(0, 1, (n, 1)) * PHYS["damping"]
    k = rng.uniform(0, 1, (n, 1)) * PHYS["stiffness"]
    chain = ChainBatch(sc, f, g, b, k)
    q, v, tau = fg.REST + rng.uniform(0, 1, (n, 3)), rng.normal(0, 3, (n, 3)), rng.normal(0, 0.02, (n, 3))
    q1, v1 = chain.step(q, v, tau)
    for i in range(n):
        d = _patched(sc[i], f[i], g[i], b[i], k[i])
        np.testing.assert_allclose(chain.mass_matrix(q)[i], d.mass_matrix(q[i]), rtol=1e-12, atol=1e-18)
        qp, vp = d.step(q[i], v[i], tau[i])
        np.testing.assert_allclose(q1[i], qp, atol=1e-12)
        np.testing.assert_allclose(v1[i], vp, atol=1e-9)


def test_a_batch_is_the_single_env_with_the_same_options_and_seed():
    """Each finger of a batch (make_vec's vector env, the closed-form backend) is the single env
    with that finger's options, reset with seed + i: the same observations (noise and delay
    included) and fingertips, and the episode values the env documents."""
    fingers = [
        {"selector": "swing", "scale": 1.1},
        {
            "selector": "linear",
            "scale": 1.2,
            "mass_factors": (0.9, 1.1, 1.2),
            "inertia_factors": (1.2, 0.8, 1.1),
            "damping": "physiological",
            "stiffness": "physiological",
            "angle_noise": 1e-3,
            "velocity_noise": 0.02,
            "observation_delay": 1,
        },
    ]
    ep = fleet.episodes(fingers, seed=7)
    assert ep.env.spec.id == finger_rl.ENV_ID and ep.env.dynamics.backend == fleet.BACKEND
    envs = []
    for i, f in enumerate(fingers):
        env = FingerTrajectoryEnv(**f)
        envs.append([env, env.reset(seed=7 + i)[0]])
    np.testing.assert_array_equal(ep.variations[1].mass_factors, (0.9, 1.1, 1.2))
    np.testing.assert_array_equal(ep.scales, [1.1, 1.2])
    teacher = Demonstrator("true")
    teacher.start(ep)
    for k in range(300):
        for i, (_, obs) in enumerate(envs):
            np.testing.assert_allclose(ep.obs[i], obs, atol=1e-9)
        a = teacher.act(ep, ep.obs)
        ep.step(a)
        for i, pair in enumerate(envs):
            pair[1], _, _, _, info = pair[0].step(a[i])
            np.testing.assert_allclose(ep.tips[i, k], info["fingertip"], atol=1e-10)
    assert ep.alive.all()


def test_sensor_noise_and_delay_are_seeded_and_delay_shows_the_past():
    fingers = [
        {"selector": "linear", "angle_noise": 1e-3, "velocity_noise": 0.02, "observation_delay": 1},
        {"selector": "linear", "observation_delay": 1},
    ]
    runs = []
    for _ in range(2):
        ep = fleet.episodes(fingers, seed=3)
        teacher = Demonstrator("true")  # on the true state: both fingers stay in range
        teacher.start(ep)
        seen, states = [], []
        for _ in range(5):
            seen.append(ep.obs)
            states.append(np.concatenate(ep.state(), 1))
            ep.step(teacher.act(ep, ep.obs))
        assert ep.alive.all()
        runs.append(np.array(seen))
    np.testing.assert_array_equal(runs[0], runs[1])
    np.testing.assert_allclose(runs[0][2:, 1, 2:], np.array(states)[1:-1, 1], atol=1e-15)  # one step late
    assert np.std(runs[0][:, 0, 2:] - runs[0][:, 1, 2:]) > 1e-4  # the noisy finger differs


@pytest.mark.parametrize(
    "bad",
    [
        dict(mass_factors=(1, 1, -1)),
        dict(inertia_factors=(1, np.nan, 1)),
        dict(angle_noise=-1e-3),
        dict(observation_delay=1.5),
        dict(damping=(-1, 0, 0)),
        dict(scale=7.0),
        dict(selector=(0.7, 0.7)),
        dict(noise_rad=1e-3),  # the old name: the env's vocabulary is the only one
    ],
)
def test_bad_finger_values_raise_one_line_errors(bad):
    with pytest.raises(FingerRLError) as err:
        fleet.make_env([{"selector": "linear", **bad}, {}])
    assert "\n" not in str(err.value)


def test_batched_nominal_reference_is_todays_controller():
    ep = fleet.episodes([{"selector": "sinusoidal", "scale": 0.9}, {"selector": "step", "scale": 1.25}])
    ref = nominal_reference()
    ref.start(ep)
    cts = [ComputedTorqueController(w, s) for w, s in zip(ep.streams, ep.scales, strict=True)]
    for _ in range(120):
        obs = ep.obs
        expected = np.stack([c(o) for c, o in zip(cts, obs, strict=True)])
        np.testing.assert_allclose(ref.act(ep, obs), expected, atol=1e-9)
        ep.step(expected)


def test_demonstrator_launch_survives_a_heavier_distal_with_the_nominal_model():
    """The step-1 failure: the computed-torque controller leaves the range at once, the warped
    launch does not."""
    ep = fleet.episodes(
        [{"selector": "sinusoidal", "mass_factors": (1, 1, 1.2), "inertia_factors": (1, 1, 1.2)}] * 2
    )
    ctl = [nominal_reference(), Demonstrator("nominal")]
    for c in ctl:
        c.start(ep)
    for _ in range(30):
        obs = ep.obs
        ep.step(np.stack([ctl[0].act(ep, obs)[0], ctl[1].act(ep, obs)[1]]))
    assert ep.failure_step[0] in (1, 2, 3) and ep.failure_step[1] == 0


def test_the_teachers_models_read_the_episode_values_the_env_draws():
    """A finger given ranges: the "true" teacher's model is the finger the env drew
    (env.variations, as info["variation"]), the nominal ones keep Table 1's masses."""
    fingers = [
        {
            "selector": "M5050",
            "scale": (0.9, 1.25),
            "mass_factors": (0.8, 1.2),
            "stiffness": ("none", "physiological"),
        }
    ] * 3
    ep = fleet.episodes(fingers, seed=5)
    drawn = ep.env.reset(seed=5)[1]["variation"]
    assert len({v["scale"] for v in drawn}) == 3  # each finger its own draw
    q, v = np.tile(fg.REST + 0.2, (3, 1)), np.full((3, 3), 0.5)
    true = finger_models(ep.variations, "true")
    for i, d in enumerate(drawn):
        env = FingerTrajectoryEnv(scale=d["scale"], mass_factors=d["mass_factors"], stiffness=d["stiffness"])
        np.testing.assert_allclose(true.mass_matrix(q)[i], env.dynamics.mass_matrix(q[i]), rtol=1e-10)
    masses = finger_models(ep.variations, "nominal-masses")
    np.testing.assert_allclose(masses.mass_matrix(q), ChainBatch(ep.scales).mass_matrix(q))
    np.testing.assert_allclose(
        masses.bias(q, v) - ChainBatch(ep.scales).bias(q, v), np.stack([d["stiffness"] for d in drawn]) * 0.2
    )
    with pytest.raises(FingerRLError):
        finger_models(ep.variations, "exact")


def test_warp_and_reference_follow_the_path_after_the_launch():
    w = np.array([[0.3, 0.7]])
    q, v, a = warped_reference(w, np.zeros_like(w), 0.5)
    t = 0.5
    u = 0.3 * math.sin(math.pi / 2 * t) + 0.7 * t
    np.testing.assert_allclose(
        q[0], [math.pi / 2 + math.pi / 2 * u, math.pi / 2 * u, math.pi / 2 * u], atol=1e-9
    )
    q0, v0, _ = warped_reference(w, np.zeros_like(w), 0.0)
    np.testing.assert_allclose(v0, 0.0, atol=1e-12)  # starts at rest
    streams = tr.selector_stream("step@0.3")[None]
    mid, rate = stream_weights(streams, 299)  # w(299) = sinusoidal, w(300) = linear (step k >= 300)
    np.testing.assert_allclose(mid[0], [0.5, 0.5])
    np.testing.assert_allclose(rate[0], [-1000.0, 1000.0])


def _tiny_actor(seed=0):
    torch.manual_seed(seed)
    x = np.random.default_rng(seed).normal(size=(64, len(gen.INPUTS)))
    return gen.Actor.fitted((16, 16), x)


def test_policy_input_is_the_envs_observation_plus_its_own_history():
    policy = gen.GeneralistPolicy(_tiny_actor())
    env = FingerTrajectoryEnv(selector="ramp", scale=1.2)
    obs, _ = env.reset()
    policy.reset(scale=1.2)
    prev, prev_obs = np.zeros(3), obs
    driver = ComputedTorqueController("ramp", 1.2)  # keeps the finger in range; the policy only watches
    for k in range(30):
        a = policy(obs)
        x = policy.last_input
        np.testing.assert_array_equal(x[:8], obs)
        assert x[8] == 1.2 and x[9] == pytest.approx(k * 1e-3)
        np.testing.assert_array_equal(x[10:13], prev)
        np.testing.assert_allclose(x[13:22], reference_features(obs[:2], prev_obs[:2], k)[0])
        np.testing.assert_array_equal(x[22:25], prev_obs[5:8])
        assert a.shape == (3,) and np.all(np.abs(a) <= 1)
        prev, prev_obs = a, obs
        obs, *_ = env.step(driver(obs))
    # the batch form builds the same input
    ep = fleet.episodes([{"selector": "ramp", "scale": 1.2}])
    st = gen.BatchedStudent(policy.actor)
    st.start(ep)
    policy.reset(scale=1.2)
    for _ in range(5):
        o = ep.obs
        x = st.inputs(ep, o)
        a = policy(o[0])
        np.testing.assert_allclose(policy.last_input, x[0])
        st.advance(o, a[None])
        ep.step(a[None])


def test_policy_interface_and_bad_inputs(tmp_path):
    policy = gen.GeneralistPolicy(_tiny_actor())
    policy.reset(scale=0.9)
    with pytest.raises(ActionError):
        policy(np.zeros(9))
    with pytest.raises(ActionError):
        policy(np.full(8, np.nan))
    with pytest.raises(FingerRLError):
        policy.reset(scale=-1)
    path = tmp_path / "g.pt"
    gen.save(path, policy.actor, {"note": "tiny"})
    data = torch.load(path, weights_only=True)  # tensors and JSON-able metadata only
    assert data["format"] == gen.FORMAT
    again = gen.load(path)
    obs = np.array([1.0, 0.0, *fg.REST, 0, 0, 0])
    policy.reset(scale=1.0)
    again.reset(scale=1.0)
    np.testing.assert_array_equal(policy(obs), again(obs))
    (tmp_path / "junk.pt").write_bytes(b"not a policy")
    with pytest.raises(CheckpointError):
        gen.load(tmp_path / "junk.pt")
    with pytest.raises(CheckpointError):
        gen.load(tmp_path / "missing.pt")
    with pytest.raises(ConfigError):
        im.GeneralistConfig.from_dict({"nope": 1})
    with pytest.raises(SelectorError):
        fleet.make_env([{"selector": (0.5, 0.6)}])


def test_robustness_table_structure_and_strict_json():
    rows = [
        r for r in rb.cases() if r["case"] in ("sinusoidal @ 1", "sinusoidal m,I x(1, 1, 1.2)", "step @ 0.9")
    ]
    assert len(rows) == 3
    policy = gen.GeneralistPolicy(_tiny_actor())
    table = rb.robustness_table(policy, rows=rows)
    assert [r["case"] for r in table] == [r["case"] for r in rows]
    for r in table:
        for who in ("policy", "reference"):
            keys = {"completed", "failure_step", "mean_mm", "std_mm", "final_mm", "command_change"}
            assert set(r[who]) == keys
            assert r[who]["completed"] == (r[who]["failure_step"] is None)
            assert 0 <= r[who]["command_change"] <= 2
    heavy = next(r for r in table if r["group"] == "mass")
    assert heavy["reference"]["failure_step"] in (1, 2, 3)  # today's controller, heavier distal
    data = json.loads(rb.to_json(table))  # strict: NaN written as null
    assert data["summary"]["rows"] == 3 and len(data["rows"]) == 3
    assert "NaN" not in rb.to_json(table)
    text = rb.format_table(table)
    assert "sinusoidal @ 1" in text and "fail@" in text


def test_tiny_training_run_is_reproducible():
    cfg = im.GeneralistConfig.from_dict(TINY_GENERALIST)
    seen = []
    a1, s1 = im.train(cfg, log=lambda s: None, on_check=lambda c, w: seen.append((c, w)))
    a2, s2 = im.train(cfg, log=lambda s: None)
    for (k, v), w in zip(a1.state_dict().items(), a2.state_dict().values(), strict=True):
        assert torch.equal(v, w), k
    strip = lambda checks: [{k: v for k, v in c.items() if k != "wall_s"} for c in checks]  # noqa: E731
    assert strip(s1["checks"]) == strip(s2["checks"]) and len(s1["checks"]) == 2
    assert s1["samples"] == s2["samples"] >= 3 * 60  # the three demonstrations complete their 60 steps
    # on_check saw every check with the weights it checked; the kept weights are the best check's
    assert [c for c, _ in seen] == s1["checks"]
    kept = next(w for c, w in seen if c["score"] == s1["best_check"]["score"])
    assert all(torch.equal(kept[k], v) for k, v in a1.state_dict().items())


def test_the_weight_average_is_an_exponential_moving_average_of_the_updates():
    net = torch.nn.Linear(3, 2)
    average = im.WeightAverage(net, 0.9)
    expected = None
    for step in range(4):
        with torch.no_grad():
            for p in net.parameters():
                p.add_(0.5 * (step + 1))
        average.update()
        now = [p.detach().clone() for p in net.parameters()]
        expected = (
            now if expected is None else [0.9 * e + 0.1 * n for e, n in zip(expected, now, strict=True)]
        )
        for got, want in zip(average.module.parameters(), expected, strict=True):
            assert torch.allclose(got, want, atol=1e-6)
    assert not torch.equal(average.module.weight, net.weight)  # the average lags the weights


def test_the_weight_average_is_torchs_averaged_model_with_its_ema_function_bit_for_bit():
    from torch.optim.swa_utils import AveragedModel, get_ema_multi_avg_fn

    torch.manual_seed(0)
    net = torch.nn.Sequential(torch.nn.Linear(5, 7), torch.nn.Linear(7, 3))
    ours = im.WeightAverage(net, 0.999)
    torchs = AveragedModel(net, multi_avg_fn=get_ema_multi_avg_fn(0.999), use_buffers=False)
    opt = torch.optim.Adam(net.parameters(), lr=1e-2)
    for _ in range(50):
        loss = net(torch.randn(16, 5)).square().mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
        ours.update()
        torchs.update_parameters(net)
    for a, b in zip(ours.module.parameters(), torchs.module.parameters(), strict=True):
        assert torch.equal(a, b)


@pytest.mark.parametrize("ema", [-0.1, 1.0, 1.5, float("nan"), "0.9"])
def test_a_bad_weight_average_decay_is_a_config_error(ema):
    with pytest.raises(ConfigError, match="ema"):
        im.GeneralistConfig.from_dict({"ema": ema})


def test_a_tiny_training_with_the_weight_average_keeps_the_averaged_student():
    cfg = im.GeneralistConfig.from_dict({**TINY_GENERALIST, "ema": 0.5})
    actor, summary = im.train(cfg, log=lambda s: None)
    plain, _ = im.train(im.GeneralistConfig.from_dict({**TINY_GENERALIST, "ema": 0}), log=lambda s: None)
    assert summary["config"]["ema"] == 0.5 and len(summary["checks"]) == 2
    assert not torch.equal(actor.net[0].weight, plain.net[0].weight)


def test_the_shipped_generalist_loads_by_name_through_load_policy():
    import finger_rl
    from finger_rl.agents.generalist import GeneralistPolicy

    policy = finger_rl.load_policy("generalist")
    assert isinstance(policy, GeneralistPolicy)
    policy.reset(scale=1.1)
    obs, _ = FingerTrajectoryEnv(selector="M5050", scale=1.1).reset()
    action = policy(obs)
    assert action.shape == (3,) and np.all(np.abs(action) <= 1)


def test_evaluate_robustness_refuses_a_bad_source_in_one_line(tmp_path):
    from conftest import run_cli

    done = run_cli("evaluate", str(tmp_path / "nothing.pt"), "--robustness", "--json")
    assert (
        done.returncode == 2 and len(done.stderr.strip().splitlines()) == 1 and "Traceback" not in done.stderr
    )


def test_absurd_but_finite_readings_give_a_finite_action():
    import finger_rl

    policy = finger_rl.load_policy("generalist")
    policy.reset(scale=1.0)
    obs = np.array([1.0, 0.0, math.pi / 2, 0.0, 0.0, 0.0, 0.0, 0.0])
    action = policy(obs * 1e300)
    assert np.all(np.isfinite(action)) and np.all(np.abs(action) <= 1)


def test_disturbance_estimate_follows_the_passive_torque_it_cannot_see():
    """The policy's own estimate (INPUTS 26-28) against the true passive torque, on physiologically
    stiff fingers (one also heavier at the distal, with 1 mrad noise), driven by the nominal teacher."""
    passive = {"damping": "physiological", "stiffness": "physiological"}
    fingers = [
        {"selector": "sinusoidal", "scale": 1.0, **passive},
        {
            "selector": "linear",
            "scale": 1.2,
            "mass_factors": (1.0, 1.0, 1.2),
            "inertia_factors": (1.0, 1.0, 1.2),
            **passive,
            "angle_noise": 1e-3,
            "velocity_noise": 0.02,
        },
    ]
    ep = fleet.episodes(fingers, horizon=300)
    teacher = Demonstrator("nominal")
    teacher.start(ep)
    memory = EpisodeMemory(ep.scales, gen.reference_of({}))
    true, nominal = finger_models(ep.variations, "true"), finger_models(ep.variations, "nominal")
    errors = []
    while not ep.done:
        obs = ep.obs
        x = memory.inputs(obs, ep.k)
        a = teacher.act(ep, obs)
        memory.advance(obs, a)
        if ep.k >= 50:
            q, v = ep.state()
            errors.append(x[:, 25:28] - (true.bias(q, v) - nominal.bias(q, v)) / 0.1)
        ep.step(a)
    # the second also holds the mass error's share, (M - M_nominal) theta_ddot
    errors = np.abs(np.array(errors))
    assert errors[:, 0].max() < 0.01 and errors[:, 1].mean() < 0.01  # action units
    assert np.all(memory.disturbance[:, 0] > 0.15)  # the stiffness torque it estimates, by 0.3 s


def test_a_residual_actor_that_outputs_zero_is_the_nominal_teacher_on_the_sensors():
    actor = gen.Actor.fitted(
        (8,), np.random.default_rng(0).normal(size=(32, len(gen.INPUTS))), base="computed-torque"
    )
    with torch.no_grad():
        actor.net[-1].weight.zero_()
        actor.net[-1].bias.zero_()
    cases = [
        {"selector": "swing", "scale": 1.2, "angle_noise": 1e-3, "velocity_noise": 0.02},
        {"selector": "M5050", "scale": 0.9, "observation_delay": 1},
    ]
    got, want = [], []
    fleet.run(cases, gen.BatchedStudent(actor), seed=3, horizon=60, record=lambda ep, o, a: got.append(a))
    fleet.run(
        cases,
        Demonstrator("nominal", observed=True),
        seed=3,
        horizon=60,
        record=lambda ep, o, a: want.append(a),
    )
    np.testing.assert_allclose(np.array(got), np.array(want), atol=1e-12)
    # the shipped base adds the disturbance estimate (INPUTS 26-28) to that computed torque
    plus = gen.Actor(actor.hidden, actor.mean, actor.std, base="computed-torque+disturbance")
    plus.load_state_dict(actor.state_dict())
    p1, p2 = gen.GeneralistPolicy(actor), gen.GeneralistPolicy(plus)
    env = FingerTrajectoryEnv(selector="linear", scale=1.0, stiffness="physiological")
    obs, _ = env.reset()
    p1.reset(scale=1.0)
    p2.reset(scale=1.0)
    for _ in range(120):
        a1, a2 = p1(obs), p2(obs)
        np.testing.assert_allclose(a2 - a1, p2.last_input[25:28], atol=1e-12)
        obs, *_ = env.step(a2)
    assert p2.last_input[25] > 0.02  # the stiffness torque it adds by 0.12 s
    with pytest.raises(ConfigError):
        im.GeneralistConfig.from_dict({"base": "nope"})


def test_a_first_generation_file_reads_its_25_inputs(tmp_path):
    actor = gen.Actor.fitted(
        (8,), np.random.default_rng(0).normal(size=(32, len(gen.INPUTS))), n_inputs=len(gen.INPUTS_V1)
    )
    gen.save(tmp_path / "v1.pt", actor, {})
    policy = gen.load(tmp_path / "v1.pt")
    assert policy.actor.n_inputs == 25 and not policy.actor.residual
    policy.reset(scale=1.0)
    obs = np.array([1.0, 0.0, *fg.REST, 0, 0, 0])
    a = policy(obs)
    want = act(actor, policy.last_input[None, :25])[0]
    np.testing.assert_allclose(a, np.clip(want, -1, 1))


def test_the_goal_skips_the_waypoint_after_a_selector_jump_only():
    step = tr.selector_stream("step")  # jumps between t = 499 and 500 ms: the 520 ms waypoint is the 13th
    assert list(rb.settling_waypoints(step)) == [12]
    for smooth in ("swing@0.25", "ramp", "sinusoidal", "M5050"):
        assert rb.settling_waypoints(tr.selector_stream(smooth)).size == 0
    r = {"completed": True, "waypoint_errors_mm": np.r_[np.ones(12), 30.0, np.ones(12)]}
    assert rb.goal_mean(r, [12]) == 1.0


@pytest.mark.heavy(15)
def test_the_shipped_generalist_meets_every_row_of_its_table():
    """What the shipped file must do, on any CPU: complete every original row of the robustness
    table and meet each row's goal (its weights are not compared with a retrain;
    docs/reproducibility.md)."""
    table = rb.robustness_table(
        finger_rl.load_policy("generalist"), reference=False, rows=rb.original_cases()
    )
    missed = [(r["case"], r["policy"]) for r in table if not r["meets_goal"]]
    assert len(table) == 71 and missed == []  # the original rows; the hardware group is a later policy's


def test_evaluate_hw_reference_goes_to_the_robustness_table_and_only_there(monkeypatch, capsys):
    from conftest import run_cli

    from finger_rl.cli import app, robustness

    done = run_cli("evaluate", "--pretrained", "--hw-reference")
    assert done.returncode == 2 and "--hw-reference applies to --robustness only" in done.stderr
    assert len(done.stderr.strip().splitlines()) == 1 and "Traceback" not in done.stderr
    seen = {}

    def fake_table(source, as_json=False, **kwargs):
        seen.update(source=source, **kwargs)
        return "table"

    monkeypatch.setattr(robustness, "run_cli", fake_table)
    assert app.main(["evaluate", "--pretrained", "--robustness", "--hw-reference"]) == 0
    assert seen == {"source": "pretrained", "hw_reference": True} and "table" in capsys.readouterr().out


def test_the_command_line_trainings_take_omp_num_threads_else_two_threads_where_there_are_two_cores(
    monkeypatch,
):
    monkeypatch.setenv("OMP_NUM_THREADS", "3")
    assert im.default_threads() == 3
    monkeypatch.setenv("OMP_NUM_THREADS", "4,1")  # a comma list: its first, as torch reads it
    assert im.default_threads() == 4
    cores = available_cores()
    for junk in ("junk", "0", "-2", "\u00b2"):  # not a positive integer: the cores decide
        monkeypatch.setenv("OMP_NUM_THREADS", junk)
        assert im.default_threads() == min(2, cores)
    monkeypatch.delenv("OMP_NUM_THREADS")
    assert im.default_threads() == min(2, cores)


def test_a_training_runs_with_the_threads_it_is_given_and_puts_them_back(monkeypatch):
    seen, before = [], torch.get_num_threads()
    monkeypatch.setattr(im, "collect", lambda *a, **k: seen.append(torch.get_num_threads()) or 1 / 0)
    try:
        for threads in (2, 3):
            with pytest.raises(ZeroDivisionError):  # stopped at its demonstrations
                im.train(im.config_for(0, TINY_GENERALIST), log=lambda _s: None, threads=threads)
            assert torch.get_num_threads() == before  # put back, even when the training raises
    finally:
        torch.set_num_threads(before)
    assert seen == [2, 3]
