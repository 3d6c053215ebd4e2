"""The ablation table from a sweep's run folders (phrit.reports.ablation)."""

from __future__ import annotations

import json
from pathlib import Path

import yaml

from phrit.reports.ablation import main as ablation_main
from tests.helpers import CONF_DIR

CONF = Path(CONF_DIR)


def test_ablation_table_from_run_folders(tmp_path):
    def summary(v):
        block = {
            k: v
            for k in (
                "v2v_recon_to_scan_mm",
                "v2s_recon_to_scan_mm",
                "v2v_scan_to_recon_mm",
                "v2s_scan_to_recon_mm",
            )
        }
        out = {
            s: {"num_scans": 2, "phrit": block, "lbs": {k: 9.0 for k in block}}
            for s in ("train", "test")
        }
        if v == 1.0:  # this run's test phase also fitted the keypoints
            out["test"]["phrit_fit"] = {k: 0.5 for k in block}
        return out

    # the runs' saved configs carry the label of their conf/ablation/*.yaml; rows follow the
    # sweep's job numbers (10 after 2), not the folder names' order
    for i, (tag, v) in ((10, ("full", 1.0)), (2, ("no_skip", 2.0))):
        run = tmp_path / f"{i}_{tag}"
        run.mkdir()
        label = yaml.safe_load((CONF / "ablation" / f"{tag}.yaml").read_text())["label"]
        (run / "config.yaml").write_text(yaml.safe_dump({"tag": tag, "label": label}))
        (run / "test_metrics.json").write_text(json.dumps({"summary": summary(v)}))
    ablation_main([str(tmp_path)])
    lines = (tmp_path / "ablation.md").read_text().splitlines()
    assert lines[2].startswith("| w/o D.S.C. | 2.000 |")
    assert lines[3].startswith("| PHRIT (full) | 1.000 | 1.000 | 1.000 | 1.000 |")
    assert lines[4].startswith("| LBS (fitted MANO-format model) | 9.000 |")
    # the keypoint + γ fit's columns (test V2S both ways): empty for a run that did not fit
    assert lines[3].endswith("| 1.000 | 1.000 | 0.500 | 0.500 |")
    assert lines[2].endswith("| 2.000 | 2.000 | – | – |")
    assert lines[4].endswith("| 9.000 | 9.000 | – | – |")
