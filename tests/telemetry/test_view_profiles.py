"""``hilbridge view`` of a run on drives of another profile (configs/lwr2_generic.yaml: standard
CiA 402 objects, no torque sensor): the log decodes with the config's profiles and the law run
again on it gives the commands on the bus within that drive's own torque resolution."""

from __future__ import annotations

import numpy as np

from hilbridge.cli import main
from hilbridge.config import load_config
from hilbridge.telemetry import entities as ent
from hilbridge.telemetry import readback

CONFIG = "configs/lwr2_generic.yaml"


def test_view_decodes_a_generic_drive_log(tmp_path, capfd):
    out = tmp_path / "run"
    assert main(["demo", "--config", CONFIG, "--laws", "adaptive", "--periods", "1", "--trajectory-period-s", "1",
                 "--transport", "virtual", "--jobs", "1", "--no-figures", "--out", str(out), "--rerun", "off"]) in (0, 1)
    capfd.readouterr()
    target = tmp_path / "view.rrd"
    assert main(["view", str(out / "adaptive.log"), "--config", CONFIG, "--trajectory-period-s", "1",
                 "--rerun", "save", str(target)]) == 0
    err = capfd.readouterr().err
    assert "within" in err and "more than the wire" not in err, err
    view = readback.read(target)
    for j in load_config(CONFIG).robot.joints:
        c, v = view.scalars[ent.joint("adaptive", j.name, "position")]
        assert len(c) >= 1000 and np.isfinite(v[:1000]).all()
