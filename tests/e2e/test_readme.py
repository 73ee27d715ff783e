"""The README's Python example runs as written."""

import re
from pathlib import Path

import matplotlib

matplotlib.use("Agg")


def test_readme_python_block_runs(capsys):
    text = (Path(__file__).resolve().parents[2] / "README.md").read_text()
    blocks = re.findall(r"```python\n(.*?)```", text, flags=re.S)
    assert blocks, "README has no python example"
    ns: dict = {}
    exec(compile(blocks[0], "README.md", "exec"), ns)
    out = capsys.readouterr().out
    assert "two-level run: ok" in out and "held: True" in out
    import matplotlib.pyplot as plt

    plt.close("all")


def test_readme_registered_model_runs_through_a_scenario(capsys):
    """The README's user-model example: registered from Python, named by a scenario (1/p² in its input map)."""
    text = (Path(__file__).resolve().parents[2] / "README.md").read_text()
    blocks = [b for b in re.findall(r"```python\n(.*?)```", text, flags=re.S) if "register_model" in b]
    assert len(blocks) == 1
    ns: dict = {}
    exec(compile(blocks[0], "README.md", "exec"), ns)
    out = capsys.readouterr().out
    assert "two-level run: ok at t = 3" in out and "held: True" in out
    sys = ns["maglev"]()
    # the generated dynamics agree with the model's 1/p² term: v' = g − k u / (m p²)
    assert abs(sys.dynamics([0.01, 0.0], [2.0])[1] - (9.81 - 1e-4 * 2.0 / (0.05 * 0.01**2))) < 1e-9


def test_ci_runs_the_readme_commands():
    """``.ci/run`` installs as the README says and runs its test command and its documentation build."""
    root = Path(__file__).resolve().parents[2]
    readme, ci = (root / "README.md").read_text(), (root / ".ci" / "run").read_text()
    test_cmd = 'pip install -e ".[test]" && python -m pytest -n auto --dist loadscope'
    assert test_cmd in readme and test_cmd in ci.splitlines()[-1]
    assert "bash scripts/setup_docs.sh && mkdocs build --strict" in readme
    assert "bash scripts/setup_docs.sh" in ci and "mkdocs build --strict" in ci
