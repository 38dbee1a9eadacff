"""The exported linear loop (analysis.sampled_loop.loop_export): what is written is what is read back, to
the bit, and what is read back is the loop the analysis analyses.

Oracles: the loaded closed loop's spectral radius and the loaded broken loops' margins
against ``loop_stability`` (which builds its own Jacobians and works on minimal
realisations); each loaded broken loop
closed at unit negative feedback against the full closed loop; the loaded human port against
the minimal realisation ``port_passivity_index`` tests, and its passivity index against the
analysis's. A damaged pair of files raises a ``ValueError`` naming the file and the field.
"""

import json
import os

import control as ct
import numpy as np
import pytest

from analysis import load_loop, save_loop
from analysis.lti.stability import loop_margins
from analysis.report import contact_setpoint
from analysis.sampled_loop.equilibrium import find_equilibrium
from analysis.sampled_loop.linearize import LoopJacobians, lifted_port_model
from analysis.sampled_loop.loop_export import hold_metadata, loop_models
from analysis.sampled_loop.loop_passivity import (
    lifted_index_sweep,
    loop_stability,
    minimal_realization,
    port_passivity_index,
)
from vtc_drake import config as vparams
from vtc_drake.scenarios import get_scenario

HOLD = "contact hold, hand set-point [2.75, 0] rad"  # spaces, commas, brackets: key encoding


@pytest.fixture(scope="module", params=["vc", "transparent"])
def exported(request, tmp_path_factory):
    s = get_scenario("contact-task")
    s.coupling = vparams.with_coupling(s.coupling, request.param)
    s.validate()
    eq = find_equilibrium(s, hand_setpoint=contact_setpoint(s))
    assert eq.converged
    J = LoopJacobians(eq)
    models = loop_models(eq, J)
    out = tmp_path_factory.mktemp(f"loop-{request.param}")
    save_loop(out, {HOLD: models, "second/hold": {"closed_loop": models["closed_loop"]}},
              {"scenario": s.name, "coupling": s.coupling.kind,
               "gains": {"B_vc": s.coupling.B_vc, "K_vc": s.coupling.K_vc},
               "holds": {HOLD: hold_metadata(eq, HOLD, in_contact=True)}})
    return eq, J, models, out


def _rho(sys):
    return float(np.max(np.abs(np.linalg.eigvals(np.asarray(sys.A, float)))))


def test_round_trip_is_bit_exact_from_the_folder_the_json_and_the_npz(exported):
    eq, _, models, out = exported
    assert sorted(p.name for p in out.iterdir()) == ["loop.json", "loop.npz"]  # no temporaries
    for path in (out, out / "loop.json", out / "loop.npz"):
        got = load_loop(path)
        assert list(got) == [HOLD, "second/hold"]
        assert list(got[HOLD]) == list(models) == ["closed_loop", "human_port",
                                                    "broken_joint_0", "broken_joint_1"]
        for name, sys in models.items():
            g = got[HOLD][name]
            for M in "ABCD":
                a, b = np.asarray(getattr(g, M)), np.asarray(getattr(sys, M))
                assert a.dtype == b.dtype == np.float64 and a.shape == b.shape
                assert a.tobytes() == b.tobytes(), (name, M)
            assert g.dt == sys.dt == eq.scenario.period
            assert g.state_labels == sys.state_labels
            assert g.input_labels == sys.input_labels
            assert g.output_labels == sys.output_labels
            assert g.name == name
    # the states keep their meaning: named after the equilibrium's state vector
    cl = models["closed_loop"]
    assert cl.state_labels == [nm.replace(".", "_") for nm in eq.names]
    assert models["broken_joint_1"].state_labels[-1] == "hold_tau1"
    meta = json.loads((out / "loop.json").read_text())
    h = meta["holds"][HOLD]
    assert h["equilibrium"]["state_names"] == eq.names
    assert np.array_equal(np.array(h["equilibrium"]["x"]), eq.x)  # JSON floats round trip
    assert h["hand_setpoint"] == list(eq.hand_setpoint)
    st = {e["name"]: e for e in h["models"]["closed_loop"]["states"]}
    assert st["device_q0"]["diagram_name"] == "device.q0"
    assert st["device_q0"]["unit"] == "rad" and st["device_v1"]["unit"] == "rad/s"
    assert h["models"]["human_port"]["lifting_N"] == 16
    assert meta["metadata"]["coupling"] == eq.scenario.coupling.kind


def test_exported_spectral_radius_and_margins_are_the_analysis(exported):
    eq, J, _, out = exported
    got = load_loop(out)[HOLD]
    st = loop_stability(eq, solvers=("CLARABEL",))  # its own Jacobians, a minimal realisation
    assert _rho(got["closed_loop"]) == pytest.approx(st.spectral_radius, abs=1e-9)
    assert 0.9 < _rho(got["closed_loop"]) < 1.0
    # the margins from the unreduced exported loop are the report's (from the minimal one)
    for j in range(J.n):
        lm = loop_margins(got[f"broken_joint_{j}"])
        ref = st.margins[j]["loop"]
        for k in ("gain_margin", "phase_margin_deg", "delay_margin_s"):
            assert getattr(lm, k) == pytest.approx(ref[k], rel=1e-6), (j, k)


def test_broken_loop_closed_at_unit_negative_feedback_is_the_closed_loop(exported):
    _, J, _, out = exported
    got = load_loop(out)[HOLD]
    rho = _rho(got["closed_loop"])
    for j in range(J.n):
        L = got[f"broken_joint_{j}"]
        assert L.input_labels == [f"held_torque[{j}]"]
        F = ct.feedback(L, 1)  # u = r − L u: the hold applies the coupling's command
        assert _rho(F) == pytest.approx(rho, abs=1e-9)
        # closed the other way (positive feedback) it is a different loop
        assert abs(_rho(ct.feedback(L, 1, sign=1)) - rho) > 1e-6


def test_loaded_human_port_is_the_port_the_passivity_index_tests(exported):
    eq, J, models, out = exported
    P = load_loop(out)[HOLD]["human_port"]
    om = np.geomspace(1.0, 0.99 * np.pi / eq.scenario.period, 60)
    r_loaded = ct.frequency_response(P, om).complex
    assert np.array_equal(r_loaded, ct.frequency_response(models["human_port"], om).complex)
    # the minimal realisation port_passivity_index reduces: same transfer, other realisation
    R = minimal_realization(lifted_port_model(eq, 16, jacobians=J))
    r_min = ct.frequency_response(R, om).complex
    scale = np.max(np.abs(r_min), axis=(0, 1))
    assert np.max(np.abs(r_loaded - r_min) / scale) < 1e-7
    idx, _, _ = lifted_index_sweep(minimal_realization(P))
    assert idx == pytest.approx(port_passivity_index(eq, 16, jacobians=J).index, rel=1e-9)


def _damage(out, how):
    jp, npz = out / "loop.json", out / "loop.npz"
    doc = json.loads(jp.read_text())
    model = doc["holds"][HOLD]["models"]["closed_loop"]
    if how == "json missing":
        jp.unlink()
    elif how == "npz missing":
        npz.unlink()
    elif how == "json corrupt":
        jp.write_text(jp.read_text()[:500])
    elif how == "npz corrupt":  # garbage with a matching hash: the npz reader must say so
        import hashlib

        npz.write_bytes(b"not a zip file")
        doc["arrays_sha256"] = hashlib.sha256(b"not a zip file").hexdigest()
        jp.write_text(json.dumps(doc))
    elif how == "npz from another save":
        data = bytearray(npz.read_bytes())
        data[len(data) // 2] ^= 1
        npz.write_bytes(bytes(data))
    elif how == "format version":
        doc["format_version"] = 99
        jp.write_text(json.dumps(doc))
    elif how == "field missing":
        del model["arrays"]
        jp.write_text(json.dumps(doc))
    elif how == "names mismatch":
        model["states"] = model["states"][:-1]
        jp.write_text(json.dumps(doc))
    elif how == "dt mismatch":
        model["dt"] = 2 * model["dt"]
        jp.write_text(json.dumps(doc))


@pytest.mark.parametrize("how, file, field", [
    ("json missing", "loop.json", "does not exist"),
    ("npz missing", "loop.npz", "arrays_file"),
    ("json corrupt", "loop.json", "not a readable JSON"),
    ("npz corrupt", "loop.npz", "not a readable .npz"),
    ("npz from another save", "loop.npz", "arrays_sha256"),
    ("format version", "loop.json", "format_version"),
    ("field missing", "loop.json", "models['closed_loop'].arrays"),
    ("names mismatch", "loop.npz", "states/inputs/outputs"),
    ("dt mismatch", "loop.json", "models['closed_loop'].dt"),
])
def test_damaged_files_raise_a_value_error_naming_the_file_and_the_field(
        exported, tmp_path, how, file, field):
    _, _, models, _ = exported
    save_loop(tmp_path, {HOLD: {"closed_loop": models["closed_loop"]}}, {})
    _damage(tmp_path, how)
    with pytest.raises(ValueError) as e:
        load_loop(tmp_path)
    msg = str(e.value)
    assert os.path.join(str(tmp_path), file) in msg and field in msg, msg


def test_stem_paths_and_bad_arguments(exported, tmp_path):
    _, _, models, _ = exported
    jp, npz = save_loop(tmp_path / "x.npz", {"h": {"closed_loop": models["closed_loop"]}})
    assert (jp.name, npz.name) == ("x.json", "x.npz")
    assert load_loop(tmp_path / "x.json")["h"]["closed_loop"].nstates == 38
    # a path without those suffixes is a folder, made if missing
    jp, _ = save_loop(tmp_path / "new" / "folder", {"h": {"closed_loop": models["closed_loop"]}})
    assert jp == tmp_path / "new" / "folder" / "loop.json"
    assert load_loop(npz)["h"]["closed_loop"].nstates == models["closed_loop"].nstates
    with pytest.raises(ValueError, match="no models"):
        save_loop(tmp_path, {"h": {"closed_loop": models["closed_loop"]}},
                  {"holds": {"other": {}}})
    with pytest.raises(ValueError, match="not a control.StateSpace"):
        save_loop(tmp_path, {"h": {"m": np.eye(2)}})
