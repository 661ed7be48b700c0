"""The README's Python example runs as written (in a temporary folder)."""

import re
from pathlib import Path

README = Path(__file__).resolve().parents[1] / "README.md"


def _block(marker: str) -> str:
    """The README code block that contains ``marker``."""
    text = README.read_text()
    i = text.index(marker)
    return text[text.rindex("```\n", 0, i) + 4:text.index("```", i)]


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


def test_readme_servicer_example_runs():
    """The README's "your own servicer in about 30 lines" builds, its rest states are the
    assembly the README's geometry gives (base centre 1 + 2 cos 45° + 0.5 m from the body's),
    its horizon step suits the grasp's modes, and 10 s of its closed loop (RK4 plant, ideal
    actuators) are clean and carry the body more than 1 m toward its target."""
    import math

    import numpy as np

    from spacempc.sim.actuators import Ideal
    from spacempc.sim.plant import RK4Plant
    from spacempc.sim.simulate import simulate

    block = _block('s = PlanarSystem("my_servicer"')
    ns: dict = {}
    exec(compile(block, "README.md", "exec"), ns)  # noqa: S102 - our own README, not user input
    bx = 1.0 + 2 * math.cos(math.pi / 4) + 0.5
    assert np.allclose(ns["x0"], [0, 0, 0, -bx, 0, 0, 0, 0] + [0] * 8, atol=1e-9)
    assert np.allclose(ns["xf"], [5, 0, 0, 5 - bx, 0, 0, 0, 0] + [0] * 8, atol=1e-9)
    ctrl = ns["ctrl"]
    res = simulate(ctrl, RK4Plant(ctrl.problem), Ideal(), ns["x0"], 10.0)
    assert set(res.status) == {"ok"}
    assert np.max(res.residual[100:]) < 0.1
    assert res.x[-1][0] > 1.0 and abs(res.x[-1][2]) < 0.1  # body_x (m), body_th (rad)


def test_readme_first_multibody_snippet_reaches_its_target():
    """The README's first ``PlanarSystem`` snippet (one servicer, a 1-link arm, six thrusters, a
    keep-out barrier for the arm's tip) is a working controller: 30 s of its closed loop (RK4
    plant, ideal actuators) from x = 0 are clean and end within 0.1 m and 0.05 rad of the base's
    target (1 m, 0.5 m, 0.2 rad)."""
    import numpy as np

    import spacempc as smp
    from spacempc.sim.actuators import Ideal
    from spacempc.sim.plant import RK4Plant
    from spacempc.sim.simulate import simulate

    block = _block('s = PlanarSystem("serv", orbit=True')
    ns: dict = {"smp": smp}
    exec(compile(block, "README.md", "exec"), ns)  # noqa: S102 - our own README, not user input
    ctrl = ns["ctrl"]
    res = simulate(ctrl, RK4Plant(ctrl.problem), Ideal(), np.zeros(8), 30.0)
    assert set(res.status) == {"ok"}
    x = res.x[-1]
    assert np.hypot(x[0] - 1.0, x[1] - 0.5) < 0.1 and abs(x[2] - 0.2) < 0.05
