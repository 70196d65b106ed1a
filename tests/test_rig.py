"""One rig type: the nominal design, the as-built truth, a calibration state and the stereo geometry are
all :class:`mirrorlab.geometry.rig.RigModel` (or a view on one), with ``T_mirror_cam`` written once."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

DATA = Path(__file__).parent / "data"
# frame changes multiply 4x4 matrices of mm-scale translations: rounding is ~1e-13 mm
ATOL = 1e-9


@pytest.fixture(scope="module")
def rr():
    from mirrorlab.scene import load_scene
    from mirrorlab.scene.realise import realise

    return realise(load_scene("jud2014-compact"), scale=0.25)


def test_every_stage_sees_the_same_camera_in_its_mirror(rr):
    from mirrorlab.calibrate.setup import state_from_rig
    from mirrorlab.stereo.geometry import from_real

    truth = rr.model()
    state = state_from_rig(rr, nominal=False)
    stereo = from_real(rr, "truth")
    assert truth.frame == "world" and state.frame == "mirror:top" and stereo.model.frame == "rig"
    for c in rr.cameras:
        ref = rr.T_mirror_cam(c)
        for T in (truth.T_mirror_cam(c), state.T_mirror_cam(state.camera_index(c)), stereo.sensor(c).T_mirror_cam):
            assert np.allclose(T, ref, rtol=0, atol=ATOL)
    assert np.allclose(state.T_ref_mirror[0], np.eye(4), rtol=0, atol=ATOL)
    assert state.T_world_ref is None and state.source == "calibration"


def test_nominal_and_truth_differ_only_where_the_rig_was_built_wrong(rr):
    n, t = rr.model(nominal=True), rr.model()
    assert n.source == "nominal" and t.source == "truth"
    assert type(n.surfaces[0]).__name__ == "DesignSurface" and type(t.surfaces[0]).__name__ == "HeightField"
    for m in n.mirror_names:
        assert np.array_equal(n.T_world_mirror(m), rr.mirrors[m].T_world_mirror_nominal)
        assert np.array_equal(t.T_world_mirror(m), rr.mirrors[m].T_world_mirror)
    assert not np.array_equal(n.T_world_cam("top"), t.T_world_cam("top"))   # assembly errors are on in this scene


def test_reframing_keeps_the_world_poses(rr):
    t = rr.model()
    T_rig_world = np.linalg.inv(rr.T_world_rig)
    r = t.reframed(T_rig_world, "rig")
    for m in t.mirror_names:
        assert np.allclose(r.T_world_mirror(m), t.T_world_mirror(m), rtol=0, atol=ATOL)
    s = t.in_mirror_frame("bottom")
    assert s.frame == "mirror:bottom" and np.allclose(s.T_ref_mirror[s.mirror_index("bottom")], np.eye(4), atol=ATOL)
    assert np.allclose(s.T_world_cam("top"), t.T_world_cam("top"), rtol=0, atol=ATOL)


def test_the_rig_round_trips_and_old_calibration_states_load(rr):
    from mirrorlab.calibrate.problem import RigState
    from mirrorlab.calibrate.setup import state_from_rig
    from mirrorlab.geometry.rig import RigModel

    t = rr.model()
    d = t.to_dict()
    back = RigModel.from_dict(d)
    assert back.to_dict() == d and back.hyperbolas == t.hyperbolas and back.frame == "world"
    # a CALIB.json state written before the rig type carried hyperbolas, source, name and frame
    st = state_from_rig(rr)
    old = st.to_dict()
    for m in old["mirrors"]:
        m.pop("hyperbola_mm")
    for k in ("source", "name", "frame"):
        old.pop(k, None)
    s2 = RigState.from_dict(old)
    assert RigState is RigModel and s2.hyperbolas is None and s2.camera_names == st.camera_names
    for a, b in zip(s2.T_ref_cam, st.T_ref_cam):
        assert np.array_equal(a, b)


def test_a_geometry_needs_the_design_hyperbolas(rr):
    from dataclasses import replace

    from mirrorlab.stereo.geometry import StereoGeometry

    with pytest.raises(ValueError, match="hyperbola"):
        StereoGeometry(replace(rr.model(), hyperbolas=None), {c: np.eye(4) for c in rr.cameras})


def test_a_calib_json_written_before_loads(rr, tmp_path):
    """CALIB.json files from before the typed results and the one rig type: the calibration and the stereo
    geometry read them (the keys users read are unchanged)."""
    import json

    from mirrorlab.calibrate.calibration import CALIB_SCHEMA, Calibration
    from mirrorlab.calibrate.setup import state_from_rig
    from mirrorlab.stereo.geometry import from_calibration

    state = state_from_rig(rr).to_dict()
    for m in state["mirrors"]:
        m.pop("hyperbola_mm")
    for k in ("source", "name", "frame"):
        state.pop(k, None)
    doc = {"schema": CALIB_SCHEMA, "model": "hyperbola:1", "converged": True, "reason": "ftol",
           "train_reprojection_rms_px": 0.5, "n_points": 10, "rejected": [], "timing_s": {"solve_s": 1.0, "detection_s": 2.0},
           "data": {"dataset": str(tmp_path / "gone"), "scene": "jud2014-compact"}, "state": state}
    p = tmp_path / "old.calib.json"
    p.write_text(json.dumps(doc))
    s = Calibration.load(p)
    assert s.ok and s.converged and s.solve_s == 1.0 and s.to_dict() == doc and s.state.hyperbolas is None
    assert s.scene == "jud2014-compact" and s.scale is None and s.kind == "rig" and s.path == p
    g = from_calibration(p, "jud2014-compact")
    assert g.source == "calibration" and g.model.hyperbolas is not None and set(g.sensors) == {"top", "bottom"}


def test_the_rig_argument_is_resolved_once(tmp_path):
    """``--rig`` / ``--geometry`` become one typed source: a scene, a dataset folder or a CALIB.json (which
    keeps the rig it was given for its designs)."""
    import json

    from mirrorlab.errors import InputError
    from mirrorlab.stereo.geometry import GeometrySource

    assert GeometrySource.resolve("jud2014-compact", "truth") == GeometrySource("scene", "jud2014-compact", "truth")
    ds = tmp_path / "ds"
    ds.mkdir()
    (ds / "manifest.json").write_text("{}")
    assert GeometrySource.resolve(str(ds), "nominal").kind == "dataset"
    assert GeometrySource.resolve(None, "nominal", near=ds / "frames" / "0000").path == str(ds.resolve())
    cal = tmp_path / "c.json"
    cal.write_text(json.dumps({"state": {}}))
    src = GeometrySource.resolve("jud2014-compact", str(cal))
    assert src.kind == "calibration" and src.scene == "jud2014-compact"
    assert GeometrySource.resolve(str(cal), "nominal").kind == "calibration"
    with pytest.raises(InputError, match="neither nominal, truth"):
        GeometrySource.resolve(None, "perfect")
    with pytest.raises(InputError, match="not inside a rendered dataset"):
        GeometrySource.resolve(None, "nominal", near=tmp_path / "elsewhere")
