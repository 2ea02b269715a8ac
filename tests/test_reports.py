"""The eval's reports: the benchmark's conditions and tuned baselines, and the real recordings."""

from __future__ import annotations

import json

import numpy as np
import pytest

from tests.conftest import TRAIN_SKIP

pytest.importorskip("torch", reason=TRAIN_SKIP)
pytestmark = pytest.mark.train

from mocapfilter.models.training.data import Take, load_takes  # noqa: E402
from mocapfilter.models.training.evalrun import run_eval  # noqa: E402
from mocapfilter.models.training.evaluate import (  # noqa: E402
    GRID_ROWS,
    OFFLINE_GOALS,
    PROTOCOL_ROWS,
    ROWS,
    Cell,
    Condition,
    benchmark_input,
    best_baseline,
    evaluate,
    format_offline,
    format_table,
    offline_config,
    run_method,
    tuned_baselines,
)
from mocapfilter.models.training.offline import config_dict  # noqa: E402
from mocapfilter.models.training.realdata import (  # noqa: E402
    JERK_GOAL,
    RGBD_SENSOR,
    ROM_GOAL,
    read_recordings,
    real_report,
    residual_sigma,
)
from tests.conftest import CMU, KINECT, SHARED, need  # noqa: E402
from tests.modelkit import random_models  # noqa: E402

PRECOG = SHARED / "data" / "kinect" / "precog"
BONN = SHARED / "data" / "rgbd" / "bonn_crowd"
BONN_INTRINSICS = (542.822841, 542.576870, 315.593520, 237.756098)  # its README


def _sine_take(name: str, subject: str, seconds: float = 12.0) -> Take:
    t = np.arange(int(seconds * 120)) / 120.0
    elbows = np.column_stack([60 + 40 * np.sin(2 * np.pi * t / 1.1), 50 + 30 * np.cos(2 * np.pi * t)])
    return Take(name, subject, 120.0, elbows, "walk")


def test_the_grid_has_every_jitter_level_with_and_without_gaps():
    assert len(PROTOCOL_ROWS) == 5 and all(not r.grid for r in PROTOCOL_ROWS)
    labels = {r.label for r in GRID_ROWS}
    for level in ("0.5 deg", "1 deg", "2 deg", "3 deg", "5 deg", "heavy tails + spikes",
                  "changing level"):
        assert {level, f"{level} + gaps"} <= labels
    assert len({r.label for r in ROWS}) == len(ROWS)


def test_rows_differing_only_in_noise_share_gaps_and_scale_the_same_jitter():
    take = _sine_take("07_01", "07")
    two, three = (next(r for r in GRID_ROWS if r.label == f"{s} deg + gaps") for s in (2, 3))
    a, b = benchmark_input(two, 0, take), benchmark_input(three, 0, take)
    np.testing.assert_array_equal(a.missing, b.missing)
    seen = ~a.missing
    np.testing.assert_allclose((b.raw - b.clean)[seen], 1.5 * (a.raw - a.clean)[seen], atol=1e-9)
    assert np.array_equal(benchmark_input(two, 0, take).raw, a.raw, equal_nan=True)


def test_baselines_are_tuned_per_condition_and_smooth_more_under_more_jitter():
    train = [_sine_take(f"01_{i:02d}", "01") for i in range(3)]
    low = tuned_baselines(train, Condition("low", "jitter", "walking", next(
        r.noise for r in GRID_ROWS if r.label == "0.5 deg")))
    high = tuned_baselines(train, Condition("high", "jitter", "walking", next(
        r.noise for r in GRID_ROWS if r.label == "5 deg")))
    assert high["sg_tuned"]["window"] > low["sg_tuned"]["window"]
    assert high["kalman_tuned"]["q"] < low["kalman_tuned"]["q"]
    assert high["one_euro_tuned"]["min_cutoff"] < low["one_euro_tuned"]["min_cutoff"]
    raw = benchmark_input(GRID_ROWS[8], 0, _sine_take("02_01", "02")).raw  # 5 deg
    tuned, fixed = run_method("sg_tuned", raw, high, {}), run_method("sg9", raw, high, {})
    assert not np.array_equal(tuned, fixed)


def test_the_table_names_the_best_baseline_and_the_goal_of_each_row():
    def cell(value: float) -> Cell:
        return Cell(rmse=[value], rmse_gaps=[value], p95=[value], smoothness=[1.0], coverage=[1.0])

    table = {"1 jitter": {"corrupt": cell(0.1), "sg9": cell(1.0), "kalman_tuned": cell(0.8),
                          "default": cell(0.72)},
             "3 deg": {"corrupt": cell(0.1), "sg9": cell(2.0), "sg_tuned": cell(1.5),
                       "default": cell(1.4)}}
    assert best_baseline(table["3 deg"]) == ("sg_tuned", 1.5)
    text = format_table(table)
    assert "| 1 jitter | 0.72 | kalman_tuned | 0.80 | 0.90 | 0.72 | <= 1 | yes |" in text
    assert "| 3 deg | 1.40 | sg_tuned | 1.50 | 0.93 | 0.70 | <= 0.9 | no |" in text


def _cell(value: float, coverage: float = 1.0) -> Cell:
    return Cell(rmse=[value], rmse_gaps=[value], p95=[value], smoothness=[1.0], coverage=[coverage])


def test_the_offline_table_compares_with_the_live_model_by_protocol_goal():
    table = {"1 jitter": {"sg9": _cell(1.0), "default": _cell(0.8), "offline": _cell(0.72)},
             "3 occlusion": {"sg9": _cell(5.0), "sg_tuned": _cell(4.0), "default": _cell(4.0),
                             "offline": _cell(3.4, 0.99)},
             "3 deg + gaps": {"sg9": _cell(8.0), "default": _cell(8.0), "offline": _cell(7.5)},
             "2 deg": {"sg9": _cell(1.0), "default": _cell(1.1)}}  # no offline: no row
    text = format_offline(table)
    assert "| 1 jitter | 0.72 | 0.80 | 0.90 | <= 1 | yes | sg9 (1.00) | 0.72 | 1.000 |" in text
    assert "| 3 occlusion | 3.40 | 4.00 | 0.85 | <= 0.8 | no | sg_tuned (4.00) | 0.85 | 0.990 |" in text
    assert "| 3 deg + gaps | 7.50 | 8.00 | 0.94 | <= 0.95 | yes | sg9 (8.00) | 0.94 | 1.000 |" in text
    assert "| 2 deg |" not in text
    assert "offline / default" in format_table(table)
    assert "offline / default" not in format_table({"2 deg": table["2 deg"]})


def _md_rows(text: str, header: str) -> list[list[str]]:
    """The cells of the markdown table that starts with ``header``."""
    lines = text.splitlines()
    start = next(i for i, line in enumerate(lines) if line.startswith(header))
    rows = []
    for line in lines[start + 2:]:
        if not line.startswith("|"):
            break
        rows.append([c.strip() for c in line.strip("|").split("|")])
    return rows


def test_a_quick_eval_scores_the_offline_model_on_every_row_and_the_real_recordings(tmp_path):
    """The whole path of ``mocapfilter eval --quick`` on two subjects: the offline model trained
    per fold (cached), its rows against the live model, and the real recordings (Kinect v2 and
    the RGB-D excerpt through the pose + depth path) with both models, as the JSON has them."""
    need(CMU)
    need(KINECT)
    need(BONN)
    work, out = tmp_path / "work", tmp_path / "out"
    text = run_eval(str(CMU), work, out, (0,), ["35", "49"], kinect=str(KINECT), quick=True,
                    rgbd=str(BONN), intrinsics=BONN_INTRINSICS)
    assert (out / "accuracy.md").read_text().rstrip("\n") == text
    record = json.loads((out / "accuracy.json").read_text())
    for held, trained_on in (("35", ["49"]), ("49", ["35"])):
        saved = json.loads((work / f"fold-{held}" / "offline" / "training.json").read_text())
        assert saved["subjects"] == trained_on
        assert saved["config"] == json.loads(json.dumps(config_dict(offline_config(0, True))))
    offline_rows = _md_rows(text, "| condition | offline | default |")
    labels = {r.label: r for r in ROWS}
    assert {row[0] for row in offline_rows} == {label for label, cells in record["rows"].items()
                                                if "offline" in cells}
    assert len(offline_rows) == len(ROWS)  # subject 35 walks, 49 does not: every row has takes
    for label, o, d, ratio, goal, met, _, _, coverage in offline_rows:
        cells = record["rows"][label]
        rmse_o, rmse_d = (float(np.mean(cells[m]["rmse"])) for m in ("offline", "default"))
        assert (o, d) == (f"{rmse_o:.2f}", f"{rmse_d:.2f}")
        assert ratio == f"{rmse_o / rmse_d:.2f}"
        assert goal == f"<= {OFFLINE_GOALS[labels[label].protocol]:g}"
        assert met == ("yes" if rmse_o / rmse_d <= OFFLINE_GOALS[labels[label].protocol] else "no")
        assert 0.9 < float(coverage) <= 1.0
    real = _md_rows(text, "| recordings | method |")
    for sensor in ("Kinect v2", RGBD_SENSOR):
        scores = record["real"][sensor]
        for model in ("default", "offline"):
            row = next(r for r in real if r[0].startswith(sensor) and r[1] == model)
            jerk_sg9 = scores["jerk"][model] / scores["jerk"]["sg9"]
            rom = np.median(np.array(scores["range_of_motion"][model])
                            / np.array(scores["range_of_motion"]["sg9"]))
            assert row[3] == f"{jerk_sg9:.2f}"
            assert row[6] == ("yes" if jerk_sg9 <= 1 / JERK_GOAL and abs(rom - 1) <= ROM_GOAL else "no")
            assert 0.0 < scores["coverage"][model] <= 1.0 and row[7] == f"{scores['coverage'][model]:.3f}"
    for sensor, scores in record["real"].items():  # the summary at the top says the same
        assert f"- Real data, {sensor} " in text
        for model in ("default", "offline"):
            verdict = "met" if scores["goal_met"][model] else "not met"
            assert f"`{model}` {verdict} (jerk {scores['jerk_over_sg9'][model]:.2f}x" in text
    assert "- Whole-take `offline`: RMSE over the live default model's met in " in text
    rgbd = record["real"][RGBD_SENSOR]
    assert rgbd["curves"] == ["bonn_crowd left", "bonn_crowd right"]
    assert 0.5 < rgbd["level"] < 5.0  # the pose path's own jitter, measured
    assert (out / "figures" / "rgbd_bonn_crowd.png").is_file()
    assert "[rgbd_bonn_crowd](figures/rgbd_bonn_crowd.png)" in text
    # cached: a second run trains nothing; a fold whose cached config differs is retrained
    onnx_file = work / "fold-35" / "offline" / "offline.onnx"
    before = onnx_file.stat().st_mtime_ns
    rows = (PROTOCOL_ROWS[0],)
    evaluate(str(CMU), work, (0,), None, ["35", "49"], progress=False, rows=rows, quick=True)
    assert onnx_file.stat().st_mtime_ns == before
    record_file = work / "fold-35" / "offline" / "training.json"
    stale = json.loads(record_file.read_text())
    stale["config"]["epochs"] += 1
    record_file.write_text(json.dumps(stale))
    evaluate(str(CMU), work, (0,), None, ["35", "49"], progress=False, rows=rows, quick=True,
             folds=["35"], methods=("sg9", "offline"))
    assert json.loads(record_file.read_text())["config"] == saved["config"]
    assert onnx_file.stat().st_mtime_ns != before


def test_real_report_scores_both_sensors_against_sg9_and_writes_plots(tmp_path):
    need(KINECT)
    need(PRECOG)
    recordings = read_recordings(KINECT.parent)
    assert {r.sensor for r in recordings} == {"Kinect v1", "Kinect v2"}
    assert sum(r.sensor == "Kinect v1" for r in recordings) == 36
    empty = next(r for r in recordings if r.name == "Seq4_10")
    assert np.isnan(empty.raw).all()
    walks = [t for t in load_takes(need(CMU), ["35"])]
    text, record = real_report(KINECT.parent, random_models(tmp_path / "m"), walks, tmp_path / "fig")
    rows = [line for line in text.splitlines()[2:] if line.startswith("|")]
    assert len(rows) == 2 * (5 + 2)  # two sensors x (linear, SG9, three tuned, two models)
    assert 1.5 < record["Kinect v1"]["level"] < 3.0 and record["Kinect v2"]["level"] < 1.0
    assert len(record["Kinect v1"]["curves"]) == 70  # Seq4_10 has no valid sample
    sg9 = next(line for line in rows if "Kinect v1" in line and "| sg9 |" in line)
    assert "| 1.00 | 1.000 (1.00-1.00) | 1.00 |" in sg9
    assert len(list((tmp_path / "fig").glob("kinect_*.png"))) == 7
    assert len(list((tmp_path / "fig").glob("precog_*.png"))) == 3


def test_residual_sigma_measures_white_noise_under_a_smooth_curve():
    rng = np.random.default_rng(0)
    t = np.arange(3000) / 30.0
    x = 60 + 30 * np.sin(2 * np.pi * 0.3 * t) + rng.normal(0, 2.0, len(t))
    assert abs(residual_sigma(x) - 2.0) < 0.1
    x[::20] = np.nan
    assert abs(residual_sigma(x) - 2.0) < 0.15
    assert np.isnan(residual_sigma(np.full(30, np.nan)))


def test_eval_with_an_rgbd_folder_needs_intrinsics_and_a_readable_listing(tmp_path, capsys):
    from mocapfilter.daemon.cli import main

    assert main(["eval", "--data", str(tmp_path), "--rgbd", str(tmp_path)]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--intrinsics" in err[0]
    (tmp_path / "associations.txt").write_text("# rgb depth\n1.0 rgb/1.png 1.0\n")
    with pytest.raises(ValueError, match="associations.txt"):
        real_report(None, {}, [], None, tmp_path, BONN_INTRINSICS)
    (tmp_path / "associations.txt").write_text("1.0 rgb/1.png 1.0 depth/1.png\n")
    with pytest.raises(ValueError, match="cannot read rgb/1.png"):
        real_report(None, {}, [], None, tmp_path, BONN_INTRINSICS)
