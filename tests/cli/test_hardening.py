"""Hardening: python -m finger_rl, --version, help texts, huge seeds,
policies on absurd inputs and their torch threads."""

import argparse
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

import finger_rl
from finger_rl.cli.app import build_parser, main
from finger_rl.errors import ActionError

ROOT = Path(__file__).resolve().parents[2]
ENV = {**os.environ, "PYTHONPATH": str(ROOT)}


def test_python_dash_m_and_version():
    out = subprocess.run(
        [sys.executable, "-m", "finger_rl", "--version"], capture_output=True, text=True, env=ENV, timeout=60
    )
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == f"finger-rl {finger_rl.__version__}"


def _walk(parser, path=()):
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            helps = {a.dest: a.help for a in action._choices_actions}
            for name, sub in action.choices.items():
                yield path + (name,), helps.get(name)
                yield from _walk(sub, path + (name,))
        elif not isinstance(action, argparse._HelpAction):
            yield path + (action.option_strings[0] if action.option_strings else action.dest,), action.help


def test_every_subcommand_and_flag_has_help():
    entries = list(_walk(build_parser()))
    assert len(entries) > 80  # the walk reaches the subcommands' flags
    empty = [" ".join(p) for p, text in entries if not (text and text.strip() and text != argparse.SUPPRESS)]
    assert empty == []


@pytest.mark.parametrize(
    "argv",
    [
        ["train", "--seed"],
        ["main", "--seed"],
        ["sweep", "--out", "x", "--seeds"],
        ["demos", "--out", "x", "--seed"],
    ],
)
def test_huge_seed_is_one_line_exit_2(argv, capsys, tmp_path):
    assert main(argv + ["99999999999999999999"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "seed" in err[0] and "Traceback" not in err[0]


def test_policy_refuses_non_finite_and_clips_absurd_inputs():
    # batched and stateless; the generalist's own test is in test_generalist
    policy = finger_rl.load_policy("specialist")
    obs = np.array([1.0, 0.0, 1.57079633, 0.0, 0.0, 0.0, 0.0, 0.0])
    for absurd in (obs * 1e300, -obs * 1e300, np.full(8, 1e30), np.stack([obs, obs * 1e300])):
        action = policy(absurd)
        assert np.all(np.isfinite(action)) and np.all(np.abs(action) <= 1)
    low, high = finger_rl.tasks.env_checks.input_bounds(8)
    assert np.array_equal(policy(obs * 1e300), policy(np.clip(obs * 1e300, low, high)))
    assert np.array_equal(policy(obs), policy(np.clip(obs, low, high)))  # in-range inputs are untouched
    for bad in (np.full(8, np.nan), np.where(obs > 0, np.inf, 0.0)):
        with pytest.raises(ActionError, match="NaN or inf"):
            policy(bad)


def test_load_policy_sets_one_torch_thread_unless_told_not_to():
    before = torch.get_num_threads()
    try:
        torch.set_num_threads(2)
        finger_rl.load_policy("pretrained", threads=None)
        assert torch.get_num_threads() == 2
        finger_rl.load_policy("pretrained")
        assert torch.get_num_threads() == 1
        with pytest.raises(ActionError, match="threads"):
            finger_rl.load_policy("pretrained", threads=0)
    finally:
        torch.set_num_threads(before)


@pytest.mark.parametrize(
    "text, limit, line",
    [
        ("", 120, ""),
        ("   \n ", 120, ""),
        ("first\nsecond", 120, "first"),
        ("\n  indented first\nsecond", 120, "indented first"),
        ("abcdef", 3, "abc"),
    ],
)
def test_first_line_quotes_an_errors_text_even_when_it_is_empty(text, limit, line):
    from finger_rl.io import first_line

    assert first_line(ValueError(text) if text else ValueError(), limit) == line
