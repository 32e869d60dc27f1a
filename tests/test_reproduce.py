"""The paper reproduction (quadsim.reproduce): each section's numbers against the paper's statements.

One full run (every section, ~30-40 s on the shared 2-core machine) is shared by the module; the
tests read its rows, records and files. Tolerances are those of the paper's own precision: values
it reads off a plot ("approx. 25 deg", "0,5 meters", "after 5 seconds") get the plot-reading margin
stated at each assert; values that are exact by construction (solved step sizes) get the solver's.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from quadsim import reproduce as rp

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
FIGURES = (
    "fig02_control_inputs.png", "fig03_positions.png", "fig04_angles.png",
    "fig05_control_inputs.png", "fig06_positions.png", "fig07_angles.png",
    "fig10_planned_x.png", "fig11_control_inputs.png", "fig12_positions.png", "fig13_angles.png",
    "fig14_checkpoints.png",
    "fig15_control_inputs.png", "fig16_positions.png", "fig17_angles.png",
)


@pytest.fixture(scope="module")
def full(tmp_path_factory):
    out = tmp_path_factory.mktemp("reproduce")
    report = rp.run(rp.SECTIONS, out, seed=rp.DEFAULT_SEED, progress=False, echo=None)
    return report, out


def _rows(report) -> dict[tuple[str, str], rp.Row]:
    return {(r.section, r.key): r for r in report.rows}


def _section(report, key: str) -> rp.SectionResult:
    return next(s for s in report.sections if s.key == key)


def test_every_figure_and_both_results_files_written(full):
    report, out = full
    for name in FIGURES:
        data = (out / name).read_bytes()
        assert data[:8] == PNG_MAGIC, name
        assert len(data) > 20_000, f"{name} is suspiciously small ({len(data)} bytes)"
    doc = json.loads((out / "results.json").read_text())
    assert doc["statements"] == len(report.rows) == len(doc["rows"]) >= 28
    assert {r["section"] for r in doc["rows"]} == set(rp.SECTIONS)
    for r in doc["rows"]:
        assert r["verdict"] in (rp.REPRODUCED, rp.DIFFERS)
        assert r["paper"] and r["measured"] and r["criterion"]
        if r["verdict"] == rp.DIFFERS:
            assert r["note"], f"row {r['section']}/{r['key']} differs without saying why"
    md = (out / "results.md").read_text()
    assert md.count("\n| ") >= len(report.rows) + 1  # header + one line per statement (+ phase table)
    for r in report.rows:
        assert r.statement.replace("|", "\\|") in md
    # The chosen Section 3 step sizes and the Fig. 14 checkpoints are recorded.
    steps = doc["sections"]["3"]["record"]["step_sizes_rad_s"]
    assert set(steps) == {"ascend_up", "ascend_down", "roll", "pitch", "yaw"}
    assert len(doc["sections"]["14"]["record"]["checkpoints_xy_m"]) == len(rp.CHECKPOINTS_XY)


def test_section3_open_loop_steps(full):
    report, _ = full
    rows = _rows(report)
    rec = _section(report, "3").record
    ends = {e["phase"]: e for e in rec["phase_ends"]}
    # Solved quantities: the solver's tolerance (the step sizes are found to 1e-7 rad/s).
    assert ends["ascent"]["xi_m"][2] == pytest.approx(0.1, abs=1e-4)
    assert rows["3", "ascent"].value == pytest.approx(0.1, abs=1e-4)
    assert abs(rows["3", "stable"].value) < 1e-6  # dz/dt at 0.5 s
    assert rows["3", "roll"].value == pytest.approx(25.0, abs=1e-3)
    assert rows["3", "pitch"].value == pytest.approx(22.0, abs=1e-3)
    assert rows["3", "yaw"].value == pytest.approx(10.0, abs=1e-3)
    steps = rec["step_sizes_rad_s"]
    # ERRATA T1: the step that turns psi positive raises rotors 2 and 4 (a positive size of the w2,w4-up pattern).
    assert steps["yaw"] > 0
    # Plausible steps: each well below hover (620.6 rad/s) and far above zero.
    for v in steps.values():
        assert 5.0 < v < 100.0
    # Independent consequences (not solved for): direction of drift, descent, thrust, stopping.
    assert ends["roll"]["xi_dot_m_s"][1] < -0.5 and ends["yaw"]["xi_m"][1] < -1.0  # -y after the roll
    assert ends["pitch"]["xi_dot_m_s"][0] > 0.5 and ends["yaw"]["xi_m"][0] > 0.5  # +x after the pitch
    assert ends["yaw"]["xi_m"][2] < ends["ascent"]["xi_m"][2] - 0.3  # descending
    assert rows["3", "thrust"].value < 0.01  # within 1 % of hover thrust while manoeuvring
    assert rows["3", "stopped"].value < 0.5  # deg/s left after each stop, vs ~100 deg/s peak rates
    # Same inputs, two formulations: equal to round-off (RK4 on each; ERRATA E7 makes them the same ODE).
    assert rows["3", "formulations"].value < 1e-9
    assert all(rows["3", k].verdict == rp.REPRODUCED for k in ("ascent", "roll", "pitch", "yaw", "descent"))


def test_section4_pd_stabilisation(full):
    report, _ = full
    rows = _rows(report)
    rec = _section(report, "4").record
    # "after 5 seconds": read off the paper's plot, so +-0.5 s on the 5 % settling time.
    assert rows["4", "z_settle"].value <= 5.5
    assert rows["4", "angle_settle"].value <= 5.5
    assert max(rec["settling_2pct_s"][k] for k in ("phi", "theta", "psi")) <= 5.0  # angles even at 2 %
    # "over 1 m" in +x and "0,5 meters" in -y (one significant digit: +-0.1 m).
    assert rows["4", "x_drift"].value > 1.0
    assert -0.6 < rows["4", "y_drift"].value < -0.4
    assert abs(rec["final_xi_m"][2]) < 0.02  # altitude back at z_d = 0 by the end (10 s)
    assert rec["allocation_saturated_steps"] == 0  # Eq. 24 exactly, never clipped
    # ERRATA E7: an independent integration of the corrected Eq. 20 agrees with the model (the PD is sampled
    # at 1e-4 s in the model, continuous in solve_ivp: 1 mm is ample), and the printed Eq. 20 falls short of 1 m.
    e7 = rec["errata_e7_final_xi_m"]
    assert e7["corrected_vs_model_max_diff_m"] < 1e-3
    assert e7["printed"][0] < 1.0 < e7["corrected"][0]


def test_section51_open_loop_trajectory(full):
    report, _ = full
    rows = _rows(report)
    rec = _section(report, "5.1").record
    assert rec["planned_distance_m"] == pytest.approx(0.671, abs=1e-3)  # closed form of the E9 profile
    # "the same": the open-loop inversion is exact up to the O(dt^2) differentiation, so far below 1 mm.
    assert rows["5.1", "x_match"].value < 1e-4
    assert rows["5.1", "yz_zero"].value < 1e-4
    # Cruise pitch = atan(A_x V / (m g)) = 0.523 deg (drag compensation), to 1 %.
    assert rows["5.1", "theta_cruise"].value == pytest.approx(0.523, rel=0.01)
    assert rows["5.1", "theta_decel"].value < -0.5
    assert rows["5.1", "w_shape"].value > 0.95 and rows["5.1", "theta_shape"].value > 0.9
    assert rec["feedforward_saturated_samples"] == 0


def test_section52_integrated_pd(full):
    report, _ = full
    rows = _rows(report)
    rec = _section(report, "5.2").record
    dist = 0.671
    # "close to the planned position after 6 seconds": within 10 % of the 0.67 m travel from 6 s on.
    assert rec["error_at_6s_m"] < 0.1 * dist
    assert rec["max_error_after_6s_m"] < 0.1 * dist
    # "keeps fluctuating ... for several seconds": not settled to 1 % until well after 6 s.
    assert rec["settling_1pct_s"] > 8.0
    assert rows["5.2", "w_oscillate"].verdict == rp.REPRODUCED
    assert rows["5.2", "yz_zero"].value < 1e-3
    # The angle-variation statement is reported as it comes out, with a reason when it differs.
    r = rows["5.2", "angles_vary"]
    assert r.verdict == rp.REPRODUCED or "range" in r.note


def test_lateral_loop_poles_flag_table3_y_gain():
    """ERRATA Q1: with K_y,P = 8.55 the linearised y loop of Eq. 29-30 is unstable; 1.85 is stable."""
    p = rp.VehicleParams()
    printed = rp.lateral_loop_poles(8.55, 0.75, 3.0, 0.75, p)
    x_gain = rp.lateral_loop_poles(1.85, 0.75, 3.0, 0.75, p)
    assert printed.real.max() > 0.3
    assert x_gain.real.max() < -0.3


def test_section14_checkpoint_flight(full):
    report, _ = full
    rows = _rows(report)
    rec = _section(report, "14").record
    n = len(rp.CHECKPOINTS_XY) - 1
    assert rows["14", "all_reached"].value == n
    assert [r["checkpoint"] for r in rec["reached"]] == list(range(1, n + 1))
    assert all(r["distance_m"] < rp.ACCEPT_RADIUS for r in rec["reached"])
    # Each leg after the first is planned from where the vehicle really was: off its checkpoint, inside the radius.
    for leg, cp in zip(rec["legs"][1:], rp.CHECKPOINTS_XY[1:]):
        off = float(np.hypot(leg["start_m"][0] - cp[0], leg["start_m"][1] - cp[1]))
        assert 0.0 < off < rp.ACCEPT_RADIUS + 0.05  # z may be off by a few cm too
    assert rows["14", "deviates"].value > 0.01
    assert rec["seed"] == rp.DEFAULT_SEED


def test_section14_seeded_and_robust(full):
    """The same seed flies the same path; another seed flies another one and still reaches every checkpoint."""
    report, _ = full
    first = _section(report, "14").record
    again = rp.section14(seed=rp.DEFAULT_SEED, progress=False).record
    other = rp.section14(seed=rp.DEFAULT_SEED + 1, progress=False).record
    assert again["reached"] == first["reached"] and again["legs"] == first["legs"]
    assert other["reached"] != first["reached"]
    assert len(other["reached"]) == len(rp.CHECKPOINTS_XY) - 1


def test_main_rejects_unknown_section(tmp_path, capsys):
    out = tmp_path / "nothing"
    assert rp.main(["3", "6", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "unknown section" in err and "'6'" in err and "5.1" in err
    assert not out.exists()  # nothing ran
    assert rp.main(["--seed", "-1", "--out", str(out)]) == 2
    assert rp.main(["--bogus"]) == 2


def test_main_runs_a_subset(full, tmp_path, capsys):
    out = tmp_path / "sub"
    assert rp.main(["5.1", "--out", str(out), "--no-progress"]) == 0
    # --strict: status 1 exactly when some statement differs (Section 5.2 has one in the full run).
    strict_5_2 = rp.main(["5.2", "--out", str(tmp_path / "strict"), "--no-progress", "--strict"])
    differs = any(r.verdict == rp.DIFFERS for r in _section(full[0], "5.2").rows)
    assert strict_5_2 == (1 if differs else 0)
    assert sorted(p.name for p in out.glob("*.png")) == [  # only Section 5.1's figures
        "fig10_planned_x.png", "fig11_control_inputs.png", "fig12_positions.png", "fig13_angles.png"]
    assert "Section 5.1" in capsys.readouterr().out
    assert rp.parse_sections(["14", "3"]) == ["3", "14"]  # paper order
    assert rp.parse_sections([]) == list(rp.SECTIONS)


def test_module_entry_point_rejects_unknown_section():
    proc = subprocess.run([sys.executable, "-m", "quadsim.reproduce", "2"], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2
    assert "unknown section" in proc.stderr


def test_figure_titles_name_their_experiment(full):
    """Every figure's title says which figure of the paper and which experiment (section) it shows."""
    report, _ = full
    paper_section = {"3": "3", "4": "4", "5.1": "5.1", "5.2": "5.2", "14": "5.1"}  # Fig. 14 is in Section 5.1
    seen = []
    for s in report.sections:
        for name, draw in s.figures.items():
            number = int(name[3:5])
            title = draw.keywords["title"]
            assert title.startswith(f"Fig. {number} - Section {paper_section[s.key]}: "), title
            assert len(title) > len(f"Fig. {number} - Section {paper_section[s.key]}: ") + 20, title
            seen.append(name)
    assert sorted(seen) == sorted(FIGURES)


def test_tiny_panels_carry_their_scale_in_the_label(full):
    """A panel far below its unit (y of Fig. 16, ~1e-7 m) is drawn scaled, the scale written in its label."""
    from quadsim import plots

    assert plots.scaled_unit(0.67, "m") == (1.0, "m")
    assert plots.scaled_unit(0.0, "m") == (1.0, "m")
    assert plots.scaled_unit(2.5e-4, "m") == (1e6, "\u00b5m")
    assert plots.scaled_unit(5e-3, "m") == (1e3, "mm")
    assert plots.scaled_unit(1.8e-7, "m") == (1e9, "nm")
    assert plots.scaled_unit(1.4e-6, "deg") == (1e6, "deg, x1e-6")
    assert plots.scaled_unit(-3.7e-8, "deg") == (1e8, "deg, x1e-8")
    report, _ = full
    xi = _section(report, "5.2").figures["fig16_positions.png"].keywords["xi"]
    peak_y = float(np.max(np.abs(xi[:, 1])))
    assert peak_y < 1e-6  # the panel the issue is about
    factor, unit = plots.scaled_unit(peak_y, "m")
    assert unit == "nm" and 1.0 <= peak_y * factor < 1000.0  # ticks read 1..999
