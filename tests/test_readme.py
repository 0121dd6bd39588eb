"""The README's Python examples run as written, at smaller sizes (a newcomer copies them)."""

import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
# What the test shrinks, and the run model it loads instead of a run's (it saves one first).
SMALLER = {"n_conditions=15, n_rollouts=5": "n_conditions=2, n_rollouts=2",
           "epochs=15": "epochs=2", "model.learn(20_000)": "model.learn(256)",
           "num_envs=1024": "num_envs=16", "num_envs=32": "num_envs=2"}
RUN_MODEL = '"runs/reproduce/models/seed0/SNN(15).pt"'


@pytest.mark.slow
def test_the_readmes_python_examples_run(tmp_path):
    blocks = re.findall(r"```python\n(.*?)```", (ROOT / "README.md").read_text(), re.DOTALL)
    assert len(blocks) >= 5
    code = "\n".join(blocks)
    for text, smaller in {**SMALLER, RUN_MODEL: "SAVED"}.items():
        assert text in code, f"the README no longer has {text!r}: update this test"
        code = code.replace(text, smaller)
    # The loading example reads a run's model; save the policy trained above as one.
    code = code.replace("from snnpc.policy_files import load_policy",
                        "from snnpc.policy_files import load_policy, save_policy\n"
                        "SAVED = 'models/SNN.pt'\n"
                        "save_policy(model.policy, SAVED, demos.metadata)")
    result = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, capture_output=True,
                            text=True, timeout=600)
    assert result.returncode == 0, result.stderr[-3000:]
    assert (tmp_path / "demos" / "demos.npz").exists()  # saved into a folder it had to make
