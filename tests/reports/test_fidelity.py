"""The fidelity table: rows from runs' metrics.json, labelled by their recorded settings."""

import json

import pytest
import yaml

from phrit.reports.fidelity import collect, main, table


def _run(folder, tag, sdf_weight, v2s, normal_weight=0.3):
    folder.mkdir(parents=True)
    cfg = {
        "tag": tag,
        "task": {
            "sampling": {"alpha": 1000.0, "part_weighting": "area"},
            "warmup": {"steps": 600, "final_lr_fraction": 0.05, "length_unit": 0.1},
            "weights": {"sdf": sdf_weight, "normal": normal_weight, "mano": 0.1},
        },
    }
    (folder / "config.yaml").write_text(yaml.safe_dump(cfg))
    metrics = {"val/v2s_recon_to_scan_mm": v2s, "val/canonical/signed_offset_mm": -0.25}
    (folder / "metrics.json").write_text(json.dumps({"metrics": metrics}))


def test_table_rows_carry_settings_and_values(tmp_path):
    _run(tmp_path / "0_a", "fidelity_default", 1.0, 0.7171)
    _run(tmp_path / "1_b", "fidelity_sdf_paper", 0.1, 0.9843, normal_weight=1.0)
    runs = collect(tmp_path)
    text = table(runs)
    rows = [line for line in text.splitlines() if line.startswith("| fidelity_")]
    assert [r.split(" | ")[0] for r in rows] == ["| fidelity_default", "| fidelity_sdf_paper"]
    assert "w_S 1, w_n 0.3," in rows[0] and "0.717" in rows[0] and "-0.250" in rows[0]
    assert "w_t 0" in rows[0]  # a run saved before E_template: its weight 0
    assert "w_S 0.1, w_n 1," in rows[1] and "0.984" in rows[1]
    assert "lr decayed to 0.05" in rows[0] and "parts area" in rows[0]
    assert " – " in rows[0]  # a metric the run did not log
    out = main([str(tmp_path)])
    assert out.read_text() == text


def test_duplicate_tags_and_missing_folders_are_errors(tmp_path):
    _run(tmp_path / "0_a", "fidelity_default", 1.0, 0.7)
    _run(tmp_path / "1_b", "fidelity_default", 1.0, 0.8)
    with pytest.raises(ValueError, match="two runs with tag"):
        collect(tmp_path)
    with pytest.raises(SystemExit, match="no such folder"):
        main([str(tmp_path / "missing")])
