"""The README's Python example runs as written (in a temporary folder)."""

import re
from pathlib import Path

README = Path(__file__).resolve().parents[1] / "README.md"


def test_readme_python_example_runs(tmp_path, monkeypatch):
    blocks = re.findall(r"```python\n(.*?)```", README.read_text(), flags=re.S)
    assert blocks, "the README has a Python example"
    monkeypatch.chdir(tmp_path)
    ns: dict = {}
    exec(compile(blocks[0], "README.md", "exec"), ns)  # noqa: S102 - our own README, not user input
    res = ns["result"]
    assert res.metrics()["final_error_m"] < 0.5
    assert (tmp_path / "out" / "my_rigid" / "trajectory.csv").exists()
    assert any((tmp_path / "out" / "my_rigid").glob("*.png"))
