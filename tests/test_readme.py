import re
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def test_ci_runs_the_readme_test_command():
    readme = (ROOT / "README.md").read_text()
    ci = (ROOT / ".ci" / "run").read_text()
    commands = re.findall(r"```sh\n(python3 -m venv .*?)\n```", readme)
    assert len(commands) == 2, commands
    run_cmd, test_cmd = commands
    assert run_cmd.endswith("hfgat run") and test_cmd.endswith("pytest")
    assert test_cmd in ci


def test_no_machine_paths_in_the_project():
    for path in ROOT.rglob("*"):
        if path.is_file() and path.suffix in {".py", ".md", ".toml", ".yml", ".yaml", ".json5", ""} \
                and ".venv" not in path.parts and ".git" not in path.parts and "runs" not in path.parts \
                and "results" not in path.parts:
            if path == Path(__file__).resolve():
                continue
            text = path.read_text(errors="ignore")
            assert "/work/" not in text and "/root/" not in text, path
