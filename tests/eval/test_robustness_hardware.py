"""The robustness table's hardware group, its base-alone column (load_policy(name, residual=False))
and the summary's hardware-set statistic and base comparison."""

import json
import math

import numpy as np
import pytest
import torch

import finger_rl
from finger_rl.agents import generalist as gen
from finger_rl.agents.generalist_step import base_action
from finger_rl.errors import CheckpointError
from finger_rl.eval import robustness as rb
from finger_rl.model import finger as fg
from finger_rl.sim.chain import ChainBatch
from finger_rl.tasks import fleet
from finger_rl.tasks.env import FingerTrajectoryEnv

torch.set_num_threads(1)


def test_residual_false_is_exactly_the_base_and_the_default_is_unchanged():
    full, alone = finger_rl.load_policy("generalist"), finger_rl.load_policy("generalist", residual=False)
    shipped = gen.load()
    assert full.residual and not alone.residual and alone.base == shipped.base != "none"
    env = FingerTrajectoryEnv(selector="swing", scale=1.1)
    obs, _ = env.reset(seed=0)
    for p in (full, alone, shipped):
        p.reset(scale=1.1)
    model = ChainBatch([1.1])
    gaps = []
    for _ in range(60):
        a_full, a_shipped, a = full(obs), shipped(obs), alone(obs)
        np.testing.assert_array_equal(a_full, a_shipped)  # the default: the policy as shipped
        # the base of the agents' own formula, from the base-alone policy's own inputs
        want = np.clip(base_action(model, alone.last_input[None], alone.base)[0], -1.0, 1.0)
        np.testing.assert_array_equal(a, want)
        gaps.append(np.abs(a_full - a).max())
        obs, *_ = env.step(a)
    assert max(gaps) > 1e-3  # the residual is not zero: the switch changes something


def test_residual_false_on_a_batch_is_the_base_of_every_finger():
    alone = finger_rl.load_policy("generalist", residual=False)
    call = alone.batched([0.9, 1.25])
    batch = fleet.episodes([{"selector": "ramp", "scale": 0.9}, {"selector": "linear", "scale": 1.25}])
    for _ in range(30):
        a = call(batch.obs)
        np.testing.assert_array_equal(a, np.clip(call.memory.base, -1.0, 1.0))
        batch.step(a)


def test_residual_false_needs_a_residual():
    with pytest.raises(CheckpointError, match="residual") as err:
        finger_rl.load_policy("specialist", residual=False)
    assert "\n" not in str(err.value)
    torch.manual_seed(0)
    plain = gen.Actor.fitted((8,), np.random.default_rng(0).normal(size=(32, len(gen.INPUTS))))
    with pytest.raises(CheckpointError, match="no residual"):
        gen.GeneralistPolicy(plain, residual=False)


def test_the_hardware_rows_cover_the_axes_and_validate():
    rows, original = rb.cases(), rb.original_cases()
    names = [r["case"] for r in rows]
    assert len(original) == 71 and names[:71] == [r["case"] for r in original]
    hw = rb.hardware_cases()
    assert names[71:] == [r["case"] for r in hw] and all(
        r["group"] == "hardware" and r["goal"] == "hardware" for r in hw
    )
    assert len({r["case"] for r in rows}) == len(rows)
    specs = [r["spec"] for r in hw]

    def values(key):
        return {np.round(np.atleast_1d(s[key])[0], 6) for s in specs if key in s and len(s) == 2}

    assert values("observation_delay") == {1, 2, 3, 5}
    assert values("action_lag") == {5, 10, 20}
    assert values("joint_friction") == {1e-3, 3e-3, 5e-3}
    assert {np.round(math.degrees(s["gravity_angle"])) for s in specs if "gravity_angle" in s} == {
        90,
        180,
        -90,
    }
    masses = [s["mass_factors"] for s in specs if len(s) == 3 and "mass_factors" in s]
    assert {min(m) for m in masses} == {max(m) for m in masses} == {0.7, 1.3}  # +-30 %, mixed and uniform
    assert len(masses) == 4
    assert all(s["inertia_factors"] == s["mass_factors"] for s in specs if "mass_factors" in s)
    stiff = [s for s in specs if s.get("stiffness") not in (None, "physiological")]
    assert np.allclose(stiff[0]["stiffness"], 2 * np.array(fg.PASSIVE_PRESETS["physiological"]["stiffness"]))
    combined = [s for s in specs if "action_lag" in s and "observation_delay" in s]
    assert {s["scale"] for s in combined} >= {0.9, 1.0, 1.25}
    for s in combined:
        assert (s["observation_delay"], s["action_lag"], s["joint_friction"]) == (3, 10.0, 3e-3)
        assert s["damping"] == s["stiffness"] == "physiological" and "gravity_angle" not in s
        assert all(0.8 <= f <= 1.2 for f in s["mass_factors"])
        assert s["selector"].split("@")[0] in ("swing", "ramp")  # moving selectors
    env = fleet.make_env(specs)  # the env validates every option
    env.reset(seed=0)
    assert env.num_envs == len(hw)
    env.close()
    # the goal: completes, mean <= 1 mm and final <= 1 mm
    r = {"completed": True, "waypoint_errors_mm": np.full(25, 0.9), "final_mm": 0.99, "mean_mm": 0.9}
    assert rb.GOALS_MM["hardware"] == (1.0, 1.0)
    row = hw[0]
    assert rb._meets(r, row, []) and not rb._meets({**r, "final_mm": 1.01}, row, [])
    assert not rb._meets({**r, "waypoint_errors_mm": np.full(25, 1.01)}, row, [])
    assert not rb._meets({**r, "completed": False}, row, [])


def test_the_base_column_is_the_residual_false_policy():
    rows = [
        r for r in rb.cases() if r["case"] in ("linear @ 1", "sinusoidal friction 3 mN m", "M5050 delay 3 ms")
    ]
    rows += [r for r in rb.cases() if r["case"] == "linear friction 3 mN m"]
    full, alone = finger_rl.load_policy("generalist"), finger_rl.load_policy("generalist", residual=False)
    table = rb.robustness_table(full, reference=False, rows=rows, base=alone)
    by_itself = rb.robustness_table(alone, reference=False, rows=rows)
    policy = rb.robustness_table(full, reference=False, rows=rows)
    for r, b, p in zip(table, by_itself, policy, strict=True):
        assert _same(r["base"], b["policy"]) and r["base_meets_goal"] == b["meets_goal"]
        assert _same(r["policy"], p["policy"])
    assert any(r["base"] != r["policy"] for r in table)
    text = rb.format_table(table)
    assert "base alone" in text and "hardware set" in text
    data = json.loads(rb.to_json(table))
    assert set(data["summary"]) >= {"original", "hardware", "base", "worse_than_base", "hardware_set"}
    assert data["rows"][0]["base"]["completed"] == table[0]["base"]["completed"]


def _same(a, b):
    """Equal results, NaN equal to NaN."""
    return json.dumps(a, sort_keys=True) == json.dumps(b, sort_keys=True)


def _r(completed, mean):
    return {
        "completed": completed,
        "failure_step": None if completed else 50,
        "mean_mm": mean,
        "std_mm": 0.0,
        "final_mm": 0.5 if completed else math.nan,
        "command_change": mean / 100,  # (a value to tell the rows apart)
    }


def _row(group, policy, base, settling=None):
    return {
        "group": group,
        "case": f"{group} {policy} {base}",
        "held_out": False,
        "goal": "hardware",
        "policy": _r(*policy),
        "meets_goal": policy[0] and policy[1] <= 1,
        "paper_mean_mm": None,
        "reference": None,
        "settling": settling,
        "base": _r(*base),
        "base_meets_goal": base[0] and base[1] <= 1,
    }


def test_hardware_statistic_and_worse_count_on_a_hand_made_table():
    table = [
        _row("hardware", (True, 0.2), (True, 1.0)),
        _row("hardware", (False, 3.0), (True, 2.0)),  # the policy's failure counts 10 mm, not 3
        _row("hardware", (True, 0.5), (False, 0.1)),  # the base's failure counts 10 mm
        # a jumping selector: the settled means count, not the whole-episode ones
        _row("hardware", (True, 9.0), (True, 9.0), {"policy_mean_mm": 0.3, "base_mean_mm": 0.2}),
        _row("paper", (True, 0.54), (True, 0.5)),  # worse by 8 %: not counted
        _row("paper", (True, 0.14), (True, 0.1)),  # worse by 40 % but 0.04 mm: not counted
        _row("mass", (True, 0.2), (True, 0.1)),  # worse by 100 % and 0.1 mm: counted
    ]
    hs = rb.hardware_set(table)
    assert hs["rows"] == 4
    assert hs["policy_mean_mm"] == pytest.approx((0.2 + 10 + 0.5 + 0.3) / 4)
    assert hs["base_mean_mm"] == pytest.approx((1.0 + 2.0 + 10 + 0.2) / 4)
    assert hs["ratio"] == pytest.approx(11.0 / 13.2) and not hs["met"]
    s = rb.summary(table)
    assert s["worse_than_base"]["rows"] == 3  # the policy's failure, the settled 0.3 vs 0.2, the mass row
    assert s["worse_than_base"]["cases"] == [table[1]["case"], table[3]["case"], table[6]["case"]]
    assert s["original"] == {"rows": 3, "met": 3} and s["hardware"] == {"rows": 4, "met": 2}
    assert s["base"]["hardware"] == {"rows": 4, "met": 1}
    # the command change over the hardware rows the policy completes (0.2, 0.5 and 9.0 mm: / 100)
    assert s["command_change"] == pytest.approx({"mean": (0.002 + 0.005 + 0.09) / 3, "largest": 0.09})
    halved = [_row("hardware", (True, 0.5), (True, 1.0)), _row("hardware", (True, 0.4), (False, 0.0))]
    assert rb.hardware_set(halved)["ratio"] == pytest.approx(0.9 / 11) and rb.hardware_set(halved)["met"]
    text = "\n".join(rb.summary_lines(s))
    assert "3/3 original rows met; hardware rows 2/4 met" in text and "NOT met" in text
    assert rb.hardware_set([r for r in table if r["group"] != "hardware"]) is None


def test_the_hw_reference_column_and_the_cli():
    from finger_rl.cli import robustness as cli

    rows = [r for r in rb.cases() if r["case"] == "linear lag 10 ms"]
    table = rb.robustness_table(
        finger_rl.load_policy("specialist"), reference=False, rows=rows, hw_reference=True
    )
    assert "base" not in table[0]  # the specialist has no residual: no base column
    hw = table[0]["hw_reference"]
    assert hw["completed"] and hw["mean_mm"] < 0.1 and table[0]["hw_reference_meets_goal"]
    assert rb.summary(table)["hw_reference"]["hardware"] == {"rows": 1, "met": 1}
    assert "CT-hw" in rb.format_table(table)
    args = cli.parser().parse_args(["generalist", "--hw-reference", "--json"])
    assert args.hw_reference and args.json
    assert cli.base_of("specialist", finger_rl.load_policy("specialist")) is None
    assert cli.main(["no/such/policy.pt"]) == 2


def test_a_hardware_policy_is_told_each_rows_delay_and_lag():
    """The table tells a hardware policy the delay and lag of each row's finger (rb.Told): its
    cells are those of the policy told them directly, and differ from the policy told none."""
    from finger_rl.agents.hardware_policy import HardwarePolicy

    names = ("M5050 delay 3 ms", "linear lag 10 ms")
    rows = [r for r in rb.cases() if r["case"] in names]
    policy = HardwarePolicy.base_only()
    assert isinstance(rb.batch_controller(policy), rb.Told)
    table = rb.robustness_table(policy, reference=False, rows=rows)

    class Controller:
        def __init__(self, delay=0, lag=0.0):
            self.told = (delay, lag)

        def start(self, batch):
            self.call = policy.batched(batch.scales, *self.told)

        def act(self, batch, obs):
            return self.call(obs)

    for row, r in zip(rows, table, strict=True):
        spec = row["spec"]
        told = Controller(spec.get("observation_delay", 0), spec.get("action_lag", 0.0))
        direct = fleet.run([spec], told, seed=0)[0]
        untold = fleet.run([spec], Controller(), seed=0)[0]
        assert r["policy"]["completed"] == direct["completed"]
        assert r["policy"]["mean_mm"] == direct["mean_mm"] or not direct["completed"]
        assert (untold["completed"], untold["mean_mm"]) != (direct["completed"], direct["mean_mm"])
