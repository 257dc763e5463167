"""research/sensitivity.py: how often a tiny nudge of the goal changes a policy's outcome."""

import json
import subprocess
import sys

import numpy as np

from tests.python.conftest import ROOT

from research import sensitivity

LEVEL = str(ROOT / "levels/exp3.ron")


def test_the_expert_cli_reports_rates_and_the_unchanged_copy_ends_as_the_original(tmp_path):
    out = tmp_path / "s.json"
    r = subprocess.run([sys.executable, "-m", "research.sensitivity", "--level", LEVEL, "--policy", "expert",
                        "--episodes", "4", "--warmup", "2", "--nudge", "0", "--nudge", "5", "--json", str(out)],
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    res = json.loads(out.read_text())
    assert res["episodes"] == 4 and res["warmup"] == 2
    assert abs(sum(res["original"].values()) - 1.0) < 1e-9
    zero, five = res["nudges"]
    assert (zero["px"], five["px"]) == (0.0, 5.0)
    # The unchanged copy is the original's exact state: it must end as the original does.
    assert res["restored_differs"] == 0.0
    assert all(0.0 <= x["differs"] <= 1.0 and 0.0 <= x["success"] <= 1.0 for x in res["nudges"])


def test_a_state_policy_is_measured_on_the_episodes_running_after_the_warmup():
    # An always-forward policy: some episodes end in the warm-up (the gripper leaves the
    # world), and those are left out; the unchanged copy (an exact state) ends as the original.
    res = sensitivity.measure(LEVEL, lambda s: np.zeros(len(s), np.int64), 6, 0, 3, [0.0], threads=1)
    assert 1 <= res["episodes"] <= 6
    assert res["restored_differs"] == 0.0


def test_bad_arguments_are_refused_with_a_message():
    for args, text in ((["--episodes", "0"], "--episodes"), (["--nudge", "nan"], "--nudge"),
                       (["--warmup", "-1"], "--warmup")):
        r = subprocess.run([sys.executable, "-m", "research.sensitivity", "--level", LEVEL, "--policy", "expert",
                            *args], capture_output=True, text=True, timeout=120)
        assert r.returncode == 2 and text in r.stderr, (args, r.stderr)
