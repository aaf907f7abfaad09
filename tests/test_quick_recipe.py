"""The quick files' GPS recipe (decision records 0039, 0045): docs/adding-a-model.md's "Keep `run`
small" snippet is what every quick file with its own gps section says."""

from __future__ import annotations

import re
from pathlib import Path

import yaml

REPO = Path(__file__).resolve().parents[1]
# the quick files with their own training set and gps section (the suite files hold a test set
# only: tools/gps_weights.py completes them with the same gps keys, its QUICK_GPS)
QUICK = ["lander_quick", "quadrotor_quick", "rover_mintime_quick"]


def _doc_snippet() -> dict:
    """The YAML block after "The vehicles' quick files" in docs/adding-a-model.md."""
    text = (REPO / "docs" / "adding-a-model.md").read_text()
    tail = text[text.index("The vehicles' quick files (`problems/*_quick.yaml`)") :]
    block = re.search(r"```yaml\n(.*?)```", tail, re.S)
    assert block is not None
    return yaml.safe_load(block.group(1))


def test_docs_snippet_is_the_quick_files_recipe():
    """Each gps key of the snippet is the file's (a mapping's entries among the file's), so the
    page a new user copies from trains what the quick files train: a [64, 64] network, 1000 Adam
    steps per iteration, 8 iterations, 4 samples, the 2000-step imitation baseline."""
    snippet = _doc_snippet()
    assert snippet["gps"]["network"]["hidden"] == [64, 64]
    for name in QUICK:
        gps = yaml.safe_load((REPO / "problems" / f"{name}.yaml").read_text())["gps"]
        for key, value in snippet["gps"].items():
            if isinstance(value, dict):
                assert value.items() <= gps[key].items(), (name, key)
            else:
                assert gps[key] == value, (name, key)
