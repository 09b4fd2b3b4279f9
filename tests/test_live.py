"""Live self-sensing: a stream of samples gives the batch estimates, bit for bit
(``smasense estimate - --follow``, ``estimators.live``)."""

from __future__ import annotations

import subprocess
import sys
import time

import numpy as np
import pandas as pd
import pytest

from smasense.estimators import FilterModel, make_estimator
from smasense.estimators.live import LiveSession
from smasense.experiments import RunData, case_scenario, run_scenario

SAMPLES = 180  # 9 s at 20 Hz: the rest, the calibration on it, a heating step


@pytest.fixture(scope="module")
def short_run():
    run = run_scenario(case_scenario("PH-L-V-medium"))
    return RunData(run.frame.iloc[:SAMPLES].reset_index(drop=True), run.meta)


def _stream_rows(frame):
    return zip(frame.time_s, frame.v_total_V, frame.v_r0_V, strict=True)


@pytest.mark.parametrize("name", ["ekf", "pf-h"])
def test_a_live_session_gives_the_batch_estimates(short_run, name):
    model = FilterModel.from_rig(short_run.rig)
    batch = make_estimator(name, model, particles=100, seed=3).run(short_run).frame
    session = LiveSession(make_estimator(name, model, particles=100, seed=3))
    got = []
    held = 0
    for row in _stream_rows(short_run.frame):
        out = session.push(*row)
        held = max(held, session.samples - len(got) - len(out))
        got += out
    got += session.close()
    assert len(got) == len(batch) and held > 10  # the rest was held, then estimated
    for col, attr in (("delta_m", "output"), ("delta_m_std", "output_std"),
                      ("temperature_K", "temperature_K"), ("stress_Pa", "stress_Pa")):
        assert np.array_equal(batch[col].to_numpy(), [getattr(e, attr) for e in got]), col


def test_follow_through_a_pipe_at_20_hz(short_run, tmp_path):
    """The DAQ's samples as CSV lines at the rig's rate; a malformed line is reported and
    skipped, the stream goes on; the streamed estimates equal the batch ones."""
    rig = short_run.rig
    rig_file = tmp_path / "rig.toml"
    rig_file.write_text(f'[rig]\nsystem = "v-wire"\npreset = "wire-table4.3"\n'
                        f'sample_rate_Hz = 20.0\nseries_resistor_ohm = 5.0\n'
                        f'ambient_temperature_K = {rig["ambient_temperature_K"]!r}\n')
    cmd = [sys.executable, "-c", "import sys; from smasense.cli import main; sys.exit(main())",
           "estimate", "-", "--follow", "--rig", str(rig_file), "--estimator", "ekf"]
    proc = subprocess.Popen(cmd, stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    proc.stdin.write("time_s,v_total_V,v_r0_V\n")
    for k, row in enumerate(_stream_rows(short_run.frame)):
        if k == 100:
            proc.stdin.write("12.0,not-a-number,0.1\n")
        proc.stdin.write(",".join(repr(float(x)) for x in row) + "\n")
        proc.stdin.flush()
        time.sleep(0.05)
    out, err = proc.communicate(timeout=120)
    assert proc.returncode == 0, err
    assert "line 102" in err and "skipped" in err and "Traceback" not in err
    lines = out.strip().splitlines()
    assert lines[0].startswith("time_s,delta_m,delta_m_std,temperature_K,stress_Pa")
    streamed = pd.DataFrame([[float(x) for x in ln.split(",")] for ln in lines[1:]],
                            columns=lines[0].split(","))
    batch = make_estimator("ekf", FilterModel.from_rig(rig)).run(short_run).frame
    assert len(streamed) == SAMPLES
    for col in ("time_s", "delta_m", "delta_m_std", "temperature_K", "stress_Pa"):
        assert np.array_equal(streamed[col].to_numpy(), batch[col].to_numpy()), col
    live = streamed.latency_s.to_numpy()[-40:]  # after the held rest: on arrival
    assert np.median(live) < 0.05


def test_follow_refuses_what_it_cannot_run(tmp_path, capsys):
    from smasense.cli import main

    for args, expect in ((["-", "--follow"], "--rig"),
                         (["-", "--follow", "--rig", "x.toml", "--out", "e.csv"], "--out"),
                         (["run.csv", "--follow", "--rig", "x.toml"], "RUN"),
                         (["-", "--rig", "x.toml"], "--follow")):
        code = main(["estimate", *args, "--estimator", "ekf"])
        err = capsys.readouterr().err
        assert code == 2 and expect in err and err.count("\n") == 1, (args, err)
