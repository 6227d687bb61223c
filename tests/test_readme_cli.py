"""Every command of the README's command-line section runs as written in a fresh folder holding what a fresh clone
has (``examples/``), succeeds, and writes what it says: JSON, PNG, logs that read back, a GIF, a generated solver,
a configuration file."""

import json
import re
import shlex
import shutil
import subprocess
import sys
from pathlib import Path

from mecanum_mpc import config, logs

ROOT = Path(__file__).resolve().parent.parent
README = ROOT / "README.md"


def _commands() -> list[str]:
    section = README.read_text(encoding="utf-8").split("## Command line", 1)[1].split("\n## ", 1)[0]
    blocks = re.findall(r"```bash\n(.*?)```", section, re.S)
    assert len(blocks) == 1, "the command-line section has one bash block"
    return [line.strip() for line in blocks[0].splitlines() if line.strip()]


def _option(words: list[str], name: str) -> str | None:
    return words[words.index(name) + 1] if name in words else None


def _check_outputs(words: list[str], cwd: Path, stdout: str) -> int:
    """Check every file the command says it writes; returns how many were checked."""
    checked = 0
    command = words[1]
    controllers = ["mpc", "pi"] if command == "compare" else [_option(words, "--controller") or "mpc"]
    if (path := _option(words, "--json")) is not None:
        data = json.loads((cwd / path).read_text())
        runs = [data[c] for c in controllers] if command == "compare" else [data]
        for run in runs:
            # a bounded step whose budget ran out is no success: the only unsuccessful steps a README run may have
            assert run["rmse_position"] > 0 and run["failures"] == run.get("steps_over_budget", 0) and "meta" in run
        checked += 1
    if (path := _option(words, "--plot")) is not None:
        assert (cwd / path).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        checked += 1
    if (path := _option(words, "--log")) is not None:
        p = Path(path)
        files = [p] if len(controllers) == 1 else [p.with_name(f"{p.stem}-{c}{p.suffix}") for c in controllers]
        for f in files:
            log = logs.read_log(cwd / f)
            assert len(log) > 1 and log.reference is not None
        checked += len(files)
    if (path := _option(words, "--animate")) is not None:
        from PIL import Image

        with Image.open(cwd / path) as img:
            assert img.format == "GIF" and img.n_frames > 1
        checked += 1
    if command == "codegen":
        out = cwd / _option(words, "--out")
        assert json.loads((out / "manifest.json").read_text())["horizon"] >= 1
        if "--build" in words:
            assert (out / "libmmpc.so").is_file()
        checked += 1
    if command == "plan":
        from mecanum_mpc import trajectory

        timed = trajectory.from_csv(cwd / _option(words, "--out"))  # a trajectory that track reads
        assert timed.t_end is not None and timed.t_end > 1.0
        checked += 1
    if command == "bench":
        assert re.search(r"^rti\s+\d", stdout, re.M), stdout
        checked += 1
    return checked


def test_every_readme_command_runs_as_written(tmp_path):
    shutil.copytree(ROOT / "examples", tmp_path / "examples")  # what a fresh clone has besides the package
    commands = _commands()
    assert len(commands) >= 6
    for line in commands:
        words = shlex.split(line)
        assert words[0] == "mecanum-mpc", line
        redirect = None
        if ">" in words:
            i = words.index(">")
            words, redirect = words[:i], words[i + 1]
        r = subprocess.run([sys.executable, "-m", "mecanum_mpc.cli", *words[1:]], capture_output=True, text=True,
                           cwd=tmp_path, timeout=300)
        assert r.returncode == 0, f"{line}\n{r.stderr}"
        checked = _check_outputs(words, tmp_path, r.stdout)
        if redirect is not None:
            (tmp_path / redirect).write_text(r.stdout)
            if redirect.endswith(".toml"):
                config.load(tmp_path / redirect)  # a valid configuration
            checked += 1
        assert checked or words[1] in ("track", "compare") and "position RMSE" in r.stdout, line
