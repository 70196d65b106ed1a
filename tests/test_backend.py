"""Mitsuba variant choice: a working libLLVM is found by itself and nothing ever aborts."""

import glob
import os
import subprocess
import sys
import warnings

import pytest

from mirrorlab.render import backend


@pytest.fixture(autouse=True)
def _isolated_cache(tmp_path, monkeypatch):
    monkeypatch.setenv("MIRRORLAB_CACHE_DIR", str(tmp_path))
    monkeypatch.delenv("MIRRORLAB_VARIANT", raising=False)
    monkeypatch.setattr(backend, "_warned_fallback", False)


def test_a_bad_library_fails_its_probe_without_harming_this_process(tmp_path):
    fake = tmp_path / "libLLVM-99.so"
    fake.write_bytes(b"not a library")
    pr = backend.probe_llvm(str(fake))
    assert pr.ok is False and pr.reason
    # the verdict is cached per file
    assert backend.probe_llvm(str(fake)).cached is True
    assert backend.probe_llvm(str(tmp_path / "missing.so")).reason == "file does not exist"


@pytest.mark.skipif(not os.path.exists("/usr/lib/x86_64-linux-gnu/libLLVM-15.so"), reason="no libLLVM 15 here")
def test_the_aborting_llvm15_is_contained_in_its_probe():
    pr = backend.probe_llvm("/usr/lib/x86_64-linux-gnu/libLLVM-15.so", use_cache=False)
    assert pr.ok is False
    assert "signal" in pr.reason or "LLVM ERROR" in pr.reason


def test_fallback_to_scalar_warns_once(tmp_path):
    fake = tmp_path / "libLLVM-42.so"
    fake.write_bytes(b"")
    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always")
        c1 = backend.select_variant(candidates=[str(fake)])
        c2 = backend.select_variant(candidates=[str(fake)])
    assert c1.variant == c2.variant == "scalar_rgb"
    assert "libllvm19" in c1.reason
    assert sum("scalar_rgb" in str(x.message) for x in w) == 1


def test_forced_and_asked_variants(monkeypatch):
    assert backend.select_variant("scalar").variant == "scalar_rgb"
    monkeypatch.setenv("MIRRORLAB_VARIANT", "scalar_rgb")
    assert backend.select_variant("llvm").reason == "forced by MIRRORLAB_VARIANT"


def test_version_parsing_and_candidate_order():
    assert backend._version_of("/usr/lib/x86_64-linux-gnu/libLLVM-19.so") == 19
    assert backend._version_of("/usr/lib/x86_64-linux-gnu/libLLVM.so.19.1") == 19
    assert backend._version_of("/usr/lib/x86_64-linux-gnu/libLLVM-14.0.6.so.1") == 14
    c = backend.llvm_candidates()
    assert all(backend._version_of(p) not in (14, 15) for p in c if p != os.environ.get("DRJIT_LIBLLVM_PATH"))


HAVE_LLVM19 = bool(glob.glob("/usr/lib/*/libLLVM-19.so") + glob.glob("/usr/lib/*/libLLVM.so.19*"))


@pytest.mark.skipif(not HAVE_LLVM19, reason="libllvm19 not installed (the README set-up installs it)")
def test_auto_choice_renders_with_llvm_in_a_fresh_process(tmp_path):
    # a fresh interpreter, as a user's script would be: choose, import mitsuba, render
    code = (
        "from mirrorlab.render import load_mitsuba\n"
        "mi, choice = load_mitsuba()\n"
        "s = mi.load_dict({'type': 'scene', 'integrator': {'type': 'path'}, 'sensor': {'type': 'perspective', 'film': {'type': 'hdrfilm', "
        "'width': 8, 'height': 8}}, 'ball': {'type': 'sphere', 'center': [0, 0, 5]}, 'sky': {'type': 'constant'}})\n"
        "import numpy as np; img = np.array(mi.render(s, spp=2))\n"
        "print(choice.variant, img.shape)\n"
    )
    env = dict(os.environ, MIRRORLAB_CACHE_DIR=str(tmp_path))
    env.pop("DRJIT_LIBLLVM_PATH", None)
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.split()[0] == "llvm_ad_rgb"


@pytest.mark.skipif(not (HAVE_LLVM19 and os.path.exists("/usr/lib/x86_64-linux-gnu/libLLVM-15.so")),
                    reason="needs both libLLVM 15 (the aborting one) and 19")
def test_a_user_pointing_drjit_at_llvm15_still_gets_a_working_render(tmp_path):
    code = (
        "from mirrorlab.render import load_mitsuba\n"
        "mi, choice = load_mitsuba()\n"
        "T = mi.ScalarTransform4f\n"
        "s = mi.load_dict({'type': 'scene', 'integrator': {'type': 'path'}, 'sensor': {'type': 'perspective', "
        "'to_world': T().look_at(origin=[0, 0, 5], target=[0, 0, 0], up=[0, 1, 0]), "
        "'film': {'type': 'hdrfilm', 'width': 16, 'height': 16}}, "
        "'ball': {'type': 'sphere', 'bsdf': {'type': 'roughconductor'}}, "
        "'board': {'type': 'rectangle', 'bsdf': {'type': 'diffuse', 'reflectance': {'type': 'checkerboard'}}, "
        "'to_world': T().translate([0, 0, -2]).scale(5)}, 'sky': {'type': 'constant'}})\n"
        "import numpy as np; img = np.array(mi.render(s, spp=4))\n"
        "print(choice.variant, choice.llvm_path)\n"
    )
    env = dict(os.environ, MIRRORLAB_CACHE_DIR=str(tmp_path), DRJIT_LIBLLVM_PATH="/usr/lib/x86_64-linux-gnu/libLLVM-15.so")
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    variant, path = out.stdout.split()
    assert variant == "llvm_ad_rgb" and "19" in os.path.basename(path)


def test_a_choice_writes_its_probes_and_prints_them_as_doctor_does(tmp_path):
    fake = tmp_path / "libLLVM-42.so"
    fake.write_bytes(b"")
    probes = (backend.probe_llvm(str(fake)), backend.probe_llvm(str(tmp_path / "missing.so")))
    c = backend.VariantChoice("scalar_rgb", None, "no working libLLVM found", probes)
    d = c.to_dict()
    assert list(d) == ["variant", "llvm_path", "reason", "probes"]
    assert [list(p) for p in d["probes"]] == [["path", "ok", "reason", "seconds", "cached"]] * 2
    assert backend.Probe.from_dict(d["probes"][1]) == c.probes[1]
    lines = c.summary_lines()
    assert lines[1] == f"  probe {tmp_path / 'missing.so'}: FAILED (file does not exist)"
    assert lines[-2:] == ["variant: scalar_rgb", "reason: no working libLLVM found"]
    assert backend.LlvmTarget(None, 2, "znver3", 8).to_dict() == {"forced": None, "threads": 2, "target_cpu": "znver3",
                                                                  "vector_width": 8}
