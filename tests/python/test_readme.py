"""Every command README.md shows runs as written.

The README's code blocks are read from the file (not copied here): each ```sh block's commands
run in bash with the built `bge` first on PATH, in a scratch folder that sees the repository's
`levels/` and `models/` as the repository root does, and each ```python block runs in a fresh
interpreter. The one command not run is `bash tools/test.sh`: it is the command running this test.
"""

import os
import pathlib
import re
import subprocess
import sys

from tests.python.conftest import ROOT, bge_bin

README = ROOT / "README.md"


def blocks(lang: str) -> list[str]:
    text = README.read_text()
    return re.findall(rf"^```{lang}\n(.*?)^```$", text, flags=re.S | re.M)


def commands(block: str) -> list[str]:
    """The block's commands: comment lines and blank lines dropped, `\\` continuations joined."""
    joined = block.replace("\\\n", " ")
    out = []
    for line in joined.splitlines():
        line = line.strip()
        if line and not line.startswith("#"):
            out.append(line)
    return out


def scratch(tmp_path: pathlib.Path) -> pathlib.Path:
    for name in ("levels", "models", "tools", "assets"):
        (tmp_path / name).symlink_to(ROOT / name)
    return tmp_path


def env_with_bge() -> dict:
    env = dict(os.environ)
    env["PATH"] = os.path.dirname(bge_bin()) + os.pathsep + env.get("PATH", "")
    return env


def run(cmd: str, cwd: pathlib.Path, timeout: int) -> subprocess.CompletedProcess:
    return subprocess.run(["bash", "-euo", "pipefail", "-c", cmd], cwd=cwd, env=env_with_bge(),
                          capture_output=True, text=True, timeout=timeout)


def test_the_readme_has_its_blocks():
    # The set-up block, the tour, and the Python example: a README without them fails here
    # rather than passing the tests below vacuously.
    assert len(blocks("sh")) >= 2, "README.md: the set-up and tour ```sh blocks"
    assert len(blocks("python")) >= 1, "README.md: a ```python example"
    setup = commands(blocks("sh")[0])
    assert setup == [
        "bash tools/run.sh eval levels/exp3.ron --policy models/exp3_distilled.onnx --episodes 100",
        "bash tools/test.sh",
    ], setup


def test_the_main_job_prints_its_table():
    # The set-up block's first command is the main job; run from the repository root as written.
    main_job = commands(blocks("sh")[0])[0]
    p = run(main_job, ROOT, timeout=1800)
    assert p.returncode == 0, p.stderr[-3000:]
    assert "| success rate |" in p.stdout, p.stdout


def test_the_tour_runs_as_written(tmp_path):
    # The tour's commands depend on each other in order (verify reads what eval recorded): they
    # run one after the other, in one scratch folder, each checked as it comes.
    cwd = scratch(tmp_path)
    tour = commands(blocks("sh")[1])
    assert len(tour) >= 5, tour
    for cmd in tour:
        p = run(cmd, cwd, timeout=1200)
        assert p.returncode == 0, f"`{cmd}` exited {p.returncode}\n{p.stdout[-2000:]}\n{p.stderr[-2000:]}"
        assert p.stdout.strip() or p.stderr.strip(), f"`{cmd}` printed nothing"
        if cmd.startswith("bge verify"):
            assert "identical" in p.stdout, p.stdout


def test_the_python_example_runs(tmp_path):
    for block in blocks("python"):
        script = tmp_path / "example.py"
        script.write_text(block)
        p = subprocess.run([sys.executable, str(script)], cwd=scratch(tmp_path), capture_output=True,
                           text=True, timeout=1200)
        assert p.returncode == 0, f"README python block failed:\n{block}\n{p.stderr[-3000:]}"
