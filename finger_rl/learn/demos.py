"""Computed-torque demonstrations as a Minari dataset, for imitation and offline-RL libraries.

    finger-rl demos --out demos/ --episodes 8 --scale 0.9 1.0 1.1 1.25
    python -c "import minari, os; os.environ['MINARI_DATASETS_PATH'] = 'demos';
               print(minari.load_dataset('finger_rl/computed-torque-v0').total_steps)"

Each episode is the registered env (finger_rl/FingerTrajectory-v0, the paper's task and reward)
driven by the model-based reference, finger_rl.control.controllers.ComputedTorqueController, for one
selector and finger scale. The recorded action is the one the env executed: the controller's,
plus Gaussian noise of `noise` action units if asked (DART-style demonstrations that show how to
recover), clipped to [-1, 1]. The dataset lands in OUT/<namespace>/<name> as Minari lays it
out, so `MINARI_DATASETS_PATH=OUT` makes `minari.load_dataset(dataset_id)` find it (d3rlpy and
imitation read Minari datasets). It is written into a temporary folder first and moved into
place whole; an existing dataset is never overwritten.

Minari (with h5py) is an extra: pip install '.[demos]'.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import tempfile
import warnings
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path

import gymnasium as gym
import numpy as np

from finger_rl import ENV_ID
from finger_rl.control.controllers import ComputedTorqueController
from finger_rl.errors import ConfigError, OutputError
from finger_rl.learn import arg_types as arg
from finger_rl.model import finger as fg
from finger_rl.tasks import trajectory as tr

DATASET_ID = "finger_rl/computed-torque-v0"


def _version() -> str:
    try:
        return version("finger_rl")
    except PackageNotFoundError:
        return "(not installed)"


def _minari():
    try:
        # an optional extra (pyproject), imported where it is used
        import minari
    except ImportError:
        raise ConfigError("Minari is not installed: pip install '.[demos]' (minari with h5py)") from None
    return minari


def record_dataset(
    out_dir,
    selectors=("sinusoidal", "linear"),
    scales=(1.0,),
    episodes: int = 1,
    noise: float = 0.0,
    seed: int = 0,
    dataset_id: str = DATASET_ID,
):
    """Record `episodes` demonstrations per (selector, scale) and write them as a Minari dataset
    under out_dir. Returns (the dataset's folder, number of episodes, total steps)."""
    minari = _minari()
    if not isinstance(episodes, int) or isinstance(episodes, bool) or episodes < 1:
        raise ConfigError(f"episodes must be a whole number >= 1, got {episodes!r}")
    if not (np.isfinite(noise) and noise >= 0):
        raise ConfigError(f"noise must be a finite number >= 0 (action units), got {noise!r}")
    scales = [fg.validate_scale(s) for s in scales]
    selectors = list(selectors)
    for sel in selectors:
        tr.selector_stream(sel)  # a bad selector fails here, before anything is recorded
    out_dir = Path(out_dir)
    target = out_dir / dataset_id
    if target.exists():
        raise OutputError(f"{target} already holds a dataset; choose another --out or remove it")
    out_dir.mkdir(parents=True, exist_ok=True)
    # built by hand: minari's collector needs jax
    from minari.data_collector.episode_buffer import (
        EpisodeBuffer,
    )

    rng = np.random.default_rng(seed)
    env = gym.make(ENV_ID)
    ctrl = ComputedTorqueController()
    episodes_out = []
    for sel in selectors:
        for scale in scales:
            for _ in range(episodes):
                episode_seed = int(rng.integers(2**31))
                obs, _ = env.reset(seed=episode_seed, options={"selector": sel, "scale": scale})
                ctrl.reset(selector=sel, scale=scale)
                observations, actions, rewards, terminations, truncations = [obs], [], [], [], []
                done = False
                while not done:
                    action = ctrl(obs)
                    if noise:
                        action = action + noise * rng.standard_normal(3)
                    action = np.clip(action, -1.0, 1.0).astype(np.float32)
                    obs, reward, terminated, truncated, _ = env.step(action)
                    done = terminated or truncated
                    observations.append(obs)
                    actions.append(action)
                    rewards.append(float(reward))
                    terminations.append(bool(terminated))
                    truncations.append(bool(truncated))
                episodes_out.append(
                    EpisodeBuffer(
                        id=len(episodes_out),
                        seed=episode_seed,
                        observations=np.array(observations),
                        actions=np.array(actions),
                        rewards=rewards,
                        terminations=terminations,
                        truncations=truncations,
                        infos={},
                    )
                )
    env.close()
    n = len(episodes_out)
    description = (
        f"{n} episodes of the computed-torque reference: selectors {[str(s) for s in selectors]}, "
        f"scales {scales}, action noise {noise:g}, seed {seed}"
    )
    with (
        tempfile.TemporaryDirectory(dir=out_dir, prefix=".demos-") as tmp,
        _datasets_root(tmp),
        warnings.catch_warnings(),
    ):
        warnings.filterwarnings("ignore", message=".*author_email.*")  # the description says who made it
        dataset = minari.create_dataset_from_buffers(
            dataset_id=dataset_id,
            buffer=episodes_out,
            env=ENV_ID,
            eval_env=ENV_ID,
            code_permalink=f"finger_rl {_version()}",
            algorithm_name="computed torque (finger_rl.control.controllers.ComputedTorqueController)",
            author="finger_rl",
            description=description,
        )
        steps = int(dataset.total_steps)
        target.parent.mkdir(parents=True, exist_ok=True)
        shutil.move(str(Path(tmp) / dataset_id), str(target))  # one rename on the same file system
    return target, n, steps


def load_dataset(out_dir, dataset_id: str = DATASET_ID):
    """The dataset written by record_dataset, through minari.load_dataset."""
    minari = _minari()
    with _datasets_root(Path(out_dir).resolve()):
        return minari.load_dataset(dataset_id)


@contextlib.contextmanager
def _datasets_root(path):
    """Minari finds datasets under $MINARI_DATASETS_PATH: point it at `path` for a while."""
    before = os.environ.get("MINARI_DATASETS_PATH")
    os.environ["MINARI_DATASETS_PATH"] = str(path)
    try:
        yield
    finally:
        if before is None:
            os.environ.pop("MINARI_DATASETS_PATH", None)
        else:
            os.environ["MINARI_DATASETS_PATH"] = before


def add_arguments(p):
    """`finger-rl demos`'s flags (the parser lives here, beside what it drives)."""
    p.add_argument(
        "--out", type=Path, required=True, help="datasets root: the dataset goes to OUT/" + DATASET_ID
    )
    p.add_argument(
        "--selector",
        type=arg.selector,
        nargs="+",
        default=["sinusoidal", "linear"],
        help="trajectories (default sinusoidal linear): names, weights w_s,w_l or streams",
    )
    p.add_argument("--scale", type=arg.scale, nargs="+", default=[1.0], help="finger scales (default 1)")
    p.add_argument(
        "--episodes", type=arg.positive_count, default=1, help="episodes per selector and scale (default 1)"
    )
    p.add_argument(
        "--noise", type=arg.noise_level, default=0.0, help="Gaussian action noise, action units (default 0)"
    )
    p.add_argument(
        "--seed", type=arg.seed, default=0, help="seed of the noise and the episode seeds (default 0)"
    )
    p.set_defaults(func=run)


def run(args) -> int:
    path, n, steps = record_dataset(args.out, args.selector, args.scale, args.episodes, args.noise, args.seed)
    print(f"wrote {n} episodes, {steps} steps: {path}")
    print(
        f"load it with MINARI_DATASETS_PATH={Path(args.out).resolve()} "
        f"and minari.load_dataset({DATASET_ID!r})"
    )
    return 0
