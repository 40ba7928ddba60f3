"""Bad input refused cleanly: a corpus of hostile and broken inputs (captures, YAML, device
URLs, angles) given to the real command line in a subprocess. Every case must give one line on
stderr, a non-zero exit, no traceback, and write nothing.

Beside the corpus, the tests of the defects it was built for: capture members refused by
their ``.npy`` headers before anything is allocated (a zip bomb costs no memory), a doubted
k0 fit not written, calibration files replaced atomically with the previous one kept, the
stage's move bound in the driver.
"""
import io
import json
import os
import shutil
import struct
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest
import yaml

from politof_node.capture import (MAX_MEMBER_BYTES, Capture, CaptureError, load_capture,
                                  save_capture)
from politof_node.config import (BACKUP_SUFFIX, DEFAULT_CALIBRATION, Calibration, ConfigError,
                                 load_calibration, load_settings, replace_file,
                                 save_calibration)

ROOT = Path(__file__).resolve().parent.parent


def run(argv, cwd, env=None, timeout=180):
    """``politof ARGV`` in a subprocess."""
    args = ["-m", "politof_node.cli", *argv]
    e = dict(os.environ)
    e["PYTHONPATH"] = os.pathsep.join([str(ROOT)] + [p for p in [e.get("PYTHONPATH")] if p])
    e.update(env or {})
    return subprocess.run([sys.executable, *args], cwd=str(cwd), env=e, capture_output=True,
                          text=True, timeout=timeout)


def tree(d: Path) -> dict:
    """Every file and directory under ``d``: relative path -> (size, mtime_ns) or 'dir'."""
    out = {}
    for p in sorted(d.rglob("*")):
        out[str(p.relative_to(d))] = "dir" if p.is_dir() else (p.stat().st_size,
                                                             p.stat().st_mtime_ns)
    return out


# ------------------------------------------------------------------------------------------
# inputs
# ------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def shared(tmp_path_factory):
    """Files every case may read (never written to): a good small capture through thick fog,
    a zip bomb, and the capture's arrays."""
    from politof_node.sim import simulate
    d = tmp_path_factory.mktemp("shared")
    cap = simulate(scene=0, fog="thick", width=64, height=48, seed=1)
    good = save_capture(d / "good.npz", cap)
    bomb = make_zip_bomb(d / "bomb.npz", cap)
    return {"dir": d, "cap": cap, "good": good, "bomb": bomb}


def arrays(cap) -> dict:
    return dict(taps=cap.taps, ambient=cap.ambient, angles_deg=np.asarray(cap.angles_deg),
                fmod_hz=np.asarray(cap.fmod_hz), K=cap.K,
                light_offset_m=np.asarray(cap.light_offset_m))


def npy_header(shape, descr="<f4") -> bytes:
    h = io.BytesIO()
    np.lib.format.write_array_header_1_0(h, {"descr": descr, "fortran_order": False,
                                             "shape": tuple(shape)})
    return h.getvalue()


def npz_with(path, cap, raw=None, **changes):
    """The capture's arrays with ``changes`` (None removes a key) and ``raw`` members
    (name -> bytes of a hand-made .npy) as an .npz at ``path``."""
    a = arrays(cap)
    for k, v in changes.items():
        if v is None:
            a.pop(k)
        else:
            a[k] = v
    for k in raw or {}:
        a.pop(k, None)
    with zipfile.ZipFile(path, "w") as z:
        for k, v in a.items():
            buf = io.BytesIO()
            np.lib.format.write_array(buf, np.asanyarray(v), allow_pickle=True)
            z.writestr(k + ".npy", buf.getvalue())
        for k, b in (raw or {}).items():
            z.writestr(k + ".npy", b)
    return path


#: the zip bomb's taps: 2 x 4 x 3600 x 3600 float32 zeros, 415 MB uncompressed (above the
#: 256 MiB member limit), a few MB compressed
BOMB_SHAPE = (2, 4, 3600, 3600)


def make_zip_bomb(path, cap):
    """A capture whose taps member is a small compressed stream of a huge array (its header
    tells the truth: the shape of all those zeros)."""
    a = arrays(cap)
    a.pop("taps")
    a["ambient"] = np.zeros(BOMB_SHAPE[:1] + BOMB_SHAPE[2:], np.float32)
    n = int(np.prod(BOMB_SHAPE)) * 4
    with zipfile.ZipFile(path, "w", compression=zipfile.ZIP_DEFLATED, compresslevel=1) as z:
        with z.open("taps.npy", "w", force_zip64=True) as f:
            f.write(npy_header(BOMB_SHAPE))
            chunk = bytes(1 << 24)
            while n > 0:
                f.write(chunk[:min(n, len(chunk))])
                n -= len(chunk)
        for k, v in a.items():
            buf = io.BytesIO()
            np.lib.format.write_array(buf, v)
            z.writestr(k + ".npy", buf.getvalue())
    return path


def corrupt_member(src, dst, name="taps.npy", offset=300):
    """``src`` with one byte of member ``name``'s data flipped (a CRC error on reading)."""
    data = bytearray(Path(src).read_bytes())
    with zipfile.ZipFile(src) as z:
        info = z.getinfo(name)
    h = info.header_offset
    n_name, n_extra = struct.unpack("<HH", data[h + 26:h + 30])
    data[h + 30 + n_name + n_extra + offset] ^= 0xFF
    Path(dst).write_bytes(bytes(data))
    return dst


def write_yaml(path, data):
    Path(path).write_text(yaml.safe_dump(data))
    return path


def calibration_with(path, **changes):
    d = yaml.safe_load(DEFAULT_CALIBRATION.read_text())
    d.update(changes)
    return write_yaml(path, d)


# ------------------------------------------------------------------------------------------
# the corpus: (name, builder(tmp, shared) -> argv)
# ------------------------------------------------------------------------------------------
def _process(cap_path, *extra):
    return ["process", str(cap_path), "--out", "out", *extra]


def _k0(cap_path, *extra):
    """``calibrate k0`` into an existing calibration.yaml (which must stay as it is)."""
    return ["calibrate", "k0", str(cap_path), "--out", "calibration.yaml", *extra]


def _with_cal(argv_fn):
    """Builders of k0 cases first put a copy of the default calibration at --out."""
    def build(t, s):
        shutil.copy(DEFAULT_CALIBRATION, t / "calibration.yaml")
        return argv_fn(t, s)
    return build


def _text(t):
    p = t / "notes.npz"
    p.write_text("taps: 1 2 3\nthis is a text file, not a capture\n")
    return p


def _huge(t, s):
    return npz_with(t / "huge.npz", s["cap"], raw={"taps": npy_header((2, 4, 2 ** 20, 2 ** 20))})


def _fog_for_k0(t, s):
    return s["good"]          # simulated through thick fog: meta sigma_t > 0


CAPTURE_CASES = [
    ("capture-text-file", lambda t, s: _process(_text(t))),
    ("capture-empty-file", lambda t, s: _process((t / "empty.npz").write_bytes(b"") or
                                                 t / "empty.npz")),
    ("capture-directory", lambda t, s: _process((t / "dir.npz").mkdir() or t / "dir.npz")),
    ("capture-missing-file", lambda t, s: _process(t / "absent.npz")),
    ("capture-device-file", lambda t, s: _process("/dev/zero")),
    ("capture-truncated-zip", lambda t, s: _process(
        (t / "trunc.npz").write_bytes(s["good"].read_bytes()[:s["good"].stat().st_size // 2])
        and t / "trunc.npz")),
    ("capture-single-npy", lambda t, s: _process(
        np.save(t / "taps.npy", s["cap"].taps) or (t / "taps.npy").rename(t / "taps.npz"))),
    ("capture-wrong-members", lambda t, s: _process(npz_with(t / "w.npz", s["cap"], taps=None,
                                                            frames=s["cap"].taps))),
    ("capture-huge-declared-shape", lambda t, s: _process(_huge(t, s))),
    ("capture-zip-bomb", lambda t, s: _process(s["bomb"])),
    ("capture-object-taps", lambda t, s: _process(npz_with(
        t / "o.npz", s["cap"], taps=np.array([{"a": 1}, None], dtype=object)))),
    ("capture-object-meta", lambda t, s: _process(npz_with(
        t / "om.npz", s["cap"], meta_json=np.array(["x", 3], dtype=object)))),
    ("capture-nan-in-K", lambda t, s: _process(npz_with(
        t / "k.npz", s["cap"], K=np.where(np.eye(3) > 0, np.nan, s["cap"].K)))),
    ("capture-inf-in-K", lambda t, s: _process(npz_with(
        t / "ki.npz", s["cap"], K=s["cap"].K * np.array([[np.inf, 1, 1], [1, 1, 1], [1, 1, 1]])))),
    ("capture-negative-fmod", lambda t, s: _process(npz_with(t / "f.npz", s["cap"],
                                                            fmod_hz=np.array(-80e6)))),
    ("capture-mismatched-ambient", lambda t, s: _process(npz_with(
        t / "a.npz", s["cap"], ambient=s["cap"].ambient[:, :10]))),
    ("capture-mismatched-depth-gt", lambda t, s: _process(npz_with(
        t / "g.npz", s["cap"], depth_gt=np.zeros((3, 3), np.float32)))),
    ("capture-mismatched-angles", lambda t, s: _process(npz_with(
        t / "an.npz", s["cap"], angles_deg=np.array([90.0, 0.0, 45.0])))),
    ("capture-int-taps", lambda t, s: _process(npz_with(
        t / "i.npz", s["cap"], taps=s["cap"].taps.astype(np.int64)))),
    ("capture-string-taps", lambda t, s: _process(npz_with(
        t / "st.npz", s["cap"], taps=np.array(["a", "b"])))),
    ("capture-nan-taps", lambda t, s: _process(npz_with(
        t / "n.npz", s["cap"], taps=np.full_like(s["cap"].taps, np.nan)))),
    ("capture-three-taps", lambda t, s: _process(npz_with(
        t / "3.npz", s["cap"], taps=s["cap"].taps[:, :3]))),
    ("capture-no-parallel-cross", lambda t, s: _process(npz_with(
        t / "45.npz", s["cap"], angles_deg=np.array([45.0, 50.0])))),
    ("capture-bad-meta-json", lambda t, s: _process(npz_with(
        t / "m.npz", s["cap"], meta_json=np.array("{not json")))),
    ("capture-corrupt-member", lambda t, s: _process(corrupt_member(
        npz_with(t / "src.npz", s["cap"]), t / "crc.npz"))),
    ("capture-garbage-header", lambda t, s: _process(npz_with(
        t / "gh.npz", s["cap"], raw={"taps": b"\x93NUMPY\x01\x00\xff\x00{garbage"}))),
    ("capture-evaluate-one-bad-of-two", lambda t, s: ["evaluate", str(s["good"]), str(_text(t)),
                                                      "--out", "eval"]),
    ("k0-text-file", _with_cal(lambda t, s: _k0(_text(t)))),
    ("k0-huge-declared-shape", _with_cal(lambda t, s: _k0(_huge(t, s)))),
    ("k0-zip-bomb", _with_cal(lambda t, s: _k0(s["bomb"]))),
    ("k0-foggy-capture", _with_cal(lambda t, s: _k0(_fog_for_k0(t, s)))),
    ("k0-empty-directory", _with_cal(lambda t, s: _k0((t / "none").mkdir() or t / "none"))),
    ("k0-out-is-a-directory", lambda t, s: ["calibrate", "k0", str(s["good"]), "--out",
                                            str((t / "cal").mkdir() or t / "cal")]),
]


def _cal_case(**changes):
    return lambda t, s: _process(s["good"], "--config", str(calibration_with(t / "c.yaml",
                                                                              **changes)))


def _settings_case(data):
    return lambda t, s: _process(s["good"], "--settings", str(write_yaml(t / "s.yaml", data)))


def _raw_config(content: bytes, flag="--config"):
    def build(t, s):
        p = t / "c.yaml"
        p.write_bytes(content)
        return _process(s["good"], flag, str(p))
    return build


YAML_CASES = [
    ("cal-not-a-mapping", _raw_config(b"- k0\n- 0.7\n")),
    ("cal-binary-garbage", _raw_config(bytes(range(256)) * 8)),
    ("cal-huge-file", _raw_config(b"# padding\n" * 200000 + b"k0: 0.7\n")),
    ("cal-invalid-yaml", _raw_config(b"k0: [0.7\nalpha: {\n")),
    ("cal-unknown-key", _cal_case(k_zero=0.7)),
    ("cal-nan-k0", _raw_config(b"k0: .nan\n")),
    ("cal-text-k0", _cal_case(k0="seventy")),
    ("cal-negative-alpha", _cal_case(alpha=-0.4)),
    ("cal-negative-saturation", _cal_case(saturation_dn=-5.0)),
    ("cal-fog-start-string", _cal_case(fog_start="plane")),
    ("cal-light-offset-length", _cal_case(light_offset_m=[0.0, 0.0])),
    ("cal-light-offset-text", _cal_case(light_offset_m=["a", "b", "c"])),
    ("cal-directory", lambda t, s: _process(s["good"], "--config",
                                            str((t / "cd").mkdir() or t / "cd"))),
    ("settings-unknown-key", _settings_case({"smoothing": 3})),
    ("settings-negative-min-depth", _settings_case({"min_depth_m": -1.0})),
    ("settings-negative-gain", _settings_case({"gain_dn_per_e": -0.01})),
    ("settings-nan-tolerance", _raw_config(b"confidence_tolerance_m: .nan\n", "--settings")),
    ("settings-wrong-phase-model", _settings_case({"phase_model": "magic"})),
    ("settings-text-amplitude", _settings_case({"min_amplitude_dn": "four"})),
    ("settings-binary-garbage", _raw_config(b"\xff\xfe\x00garbage\x80\x81", "--settings")),
]


def _stage(url, action="status"):
    return lambda t, s: ["stage", action, "--stage", url]


def _capture_sensor(url):
    return lambda t, s: ["capture", "--angles", "90", "--out", "cap.npz", "--sensor", url]


URL_CASES = [
    ("url-unknown-scheme", _stage("ftp://stage")),
    ("url-no-scheme", _stage("stage")),
    ("url-serial-missing-serial", _stage("serial://")),
    ("url-serial-absent", _stage("serial://99999999")),
    ("url-sim-bad-parameter", _stage("sim://stage?time_scale=fast")),
    ("url-sensor-bad-vid-pid", _capture_sensor("usb://zzzz:0001/X")),
    ("url-sensor-absent", _capture_sensor("usb://1209:0001/NOSUCHSERIAL")),
    ("url-sensor-unknown-scheme", _capture_sensor("gopher://sensor")),
]

ANGLE_CASES = [
    ("angle-1e308", lambda t, s: ["stage", "move", "1e308"]),
    ("angle-inf", lambda t, s: ["stage", "move", "inf"]),
    ("angle-minus-inf", lambda t, s: ["stage", "move", "--", "-inf"]),
    ("angle-nan", lambda t, s: ["stage", "move", "nan"]),
    ("angle-text", lambda t, s: ["stage", "move", "forty-five"]),
    ("angle-beyond-a-turn", lambda t, s: ["stage", "move", "361"]),
    ("angle-missing", lambda t, s: ["stage", "move"]),
    # CaptureOnce-like: a capture at an angle the stage driver refuses
    ("capture-angle-1e308", lambda t, s: ["capture", "--angles", "1e308,90", "--out",
                                          "cap.npz"]),
]

CASES = CAPTURE_CASES + YAML_CASES + URL_CASES + ANGLE_CASES


#: runs each case's argv in its own process, forked from one that has imported the command
#: line once (each child is a fresh process as far as the case can tell: its own stdout,
#: stderr, working directory and exit status; an exception it does not handle prints its
#: traceback and exits 1, as the interpreter does)
FORK_RUNNER = r"""
import json, os, sys, traceback
from politof_node import cli
cli.build_parser()
results = []
for job in json.loads(sys.stdin.read()):
    sys.stdout.flush()
    sys.stderr.flush()
    pid = os.fork()
    if pid == 0:
        os.chdir(job["cwd"])
        for fd, name in ((1, "stdout"), (2, "stderr")):
            f = os.open(job[name], os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
            os.dup2(f, fd)
            os.close(f)
        argv = job["argv"]
        try:
            code = cli.main(argv)
        except SystemExit as e:
            code = e.code if isinstance(e.code, int) else (0 if e.code is None else 1)
        except BaseException:
            traceback.print_exc()
            code = 1
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(int(code or 0))
    _, status = os.waitpid(pid, 0)
    results.append(os.waitstatus_to_exitcode(status))
print(json.dumps(results))
"""


@pytest.fixture(scope="module")
def corpus(tmp_path_factory, shared):
    """Every case built in its own directory and run; name -> (argv, exit status, stdout,
    stderr, tree before, tree after, calibration text before and after)."""
    jobs, dirs = [], []
    logs = tmp_path_factory.mktemp("logs")
    for name, build in CASES:
        d = tmp_path_factory.mktemp(name)
        argv = [str(a) for a in build(d, shared)]
        cal = d / "calibration.yaml"
        dirs.append((name, d, argv, tree(d), cal.read_text() if cal.exists() else None))
        jobs.append({"argv": argv, "cwd": str(d), "stdout": str(logs / f"{name}.out"),
                     "stderr": str(logs / f"{name}.err")})
    e = dict(os.environ)
    e["PYTHONPATH"] = os.pathsep.join([str(ROOT)] + [p for p in [e.get("PYTHONPATH")] if p])
    r = subprocess.run([sys.executable, "-c", FORK_RUNNER], input=json.dumps(jobs), text=True,
                       capture_output=True, env=e, cwd=str(ROOT), timeout=900)
    assert r.returncode == 0, r.stderr[-3000:]
    statuses = json.loads(r.stdout.splitlines()[-1])
    out = {}
    for (name, d, argv, before, cal_text), job, status in zip(dirs, jobs, statuses):
        cal = d / "calibration.yaml"
        out[name] = dict(argv=argv, status=status, stdout=Path(job["stdout"]).read_text(),
                         stderr=Path(job["stderr"]).read_text(), before=before, after=tree(d),
                         cal_before=cal_text, cal_after=cal.read_text() if cal.exists() else None)
    return out


def test_the_corpus_has_at_least_40_bad_inputs():
    names = [n for n, _ in CASES]
    assert len(set(names)) == len(names)
    assert len(CASES) >= 40
    kinds = {n.split("-")[0] for n in names}
    assert {"capture", "k0", "cal", "settings", "url", "angle"} <= kinds


@pytest.mark.parametrize("name", [n for n, _ in CASES])
def test_bad_input_gives_one_line_and_writes_nothing(corpus, name):
    r = corpus[name]
    lines = [ln for ln in r["stderr"].splitlines() if ln.strip()]
    assert r["status"] != 0, r
    assert "Traceback" not in r["stdout"] + r["stderr"], r["stderr"]
    assert len(lines) == 1, (r["argv"], r["stderr"])
    assert "error" in lines[0], lines[0]
    assert r["after"] == r["before"], r["argv"]
    assert r["cal_after"] == r["cal_before"]


def test_the_corpus_runs_the_real_command_line(tmp_path, shared):
    """Two cases through ``python -m politof_node.cli`` itself give what the runner gave."""
    for name, build in (CASES[0], ANGLE_CASES[0]):
        argv = [str(a) for a in build(tmp_path, shared)]
        r = run(argv, tmp_path)
        lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
        assert r.returncode == 2 and len(lines) == 1 and "Traceback" not in r.stderr, r.stderr


# ------------------------------------------------------------------------------------------
# defect 1: members refused by their headers, before anything is allocated
# ------------------------------------------------------------------------------------------
def test_huge_declared_shape_is_refused_by_its_header(tmp_path, shared):
    p = _huge(tmp_path, shared)
    with pytest.raises(CaptureError, match=r"taps: declares .* beyond the 256 MiB limit"):
        load_capture(p)


def test_member_limit_is_overridable(tmp_path, shared):
    cap = shared["cap"]
    assert cap.taps.nbytes < MAX_MEMBER_BYTES
    with pytest.raises(CaptureError, match="taps: declares"):
        load_capture(shared["good"], max_member_bytes=cap.taps.nbytes - 1)
    with pytest.raises(CaptureError, match="together"):
        load_capture(shared["good"], max_capture_bytes=cap.taps.nbytes)
    assert load_capture(shared["good"], max_member_bytes=cap.taps.nbytes).shape == (48, 64)


def test_zip_bomb_is_refused_without_decompressing(shared):
    """The bomb's taps are 415 MB uncompressed; refusing it must not cost that memory (the
    old loader decompressed it all, then refused the shape)."""
    code = (
        "import resource, sys\n"
        "from politof_node.capture import CaptureError, load_capture\n"
        "before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss\n"
        "try:\n"
        f"    load_capture({str(shared['bomb'])!r})\n"
        "    print('loaded')\n"
        "except CaptureError as e:\n"
        "    print('refused', e)\n"
        "except MemoryError:\n"
        "    print('memory error')\n"
        "after = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss\n"
        "print((after - before) // 1024)\n")
    e = dict(os.environ, PYTHONPATH=str(ROOT))
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=e,
                       cwd=str(ROOT), timeout=300)
    out = r.stdout.splitlines()
    assert out and out[0].startswith("refused") and "taps: declares" in out[0], r.stdout + r.stderr
    assert int(out[-1]) < 50, f"refusing the bomb grew RSS by {out[-1]} MiB"
    assert 100 * shared["bomb"].stat().st_size < int(np.prod(BOMB_SHAPE)) * 4


def test_no_member_data_is_read_when_shapes_disagree(tmp_path, shared, monkeypatch):
    """Members whose declared shapes disagree are refused from their headers alone."""
    import politof_node.capture as capture_mod
    p = npz_with(tmp_path / "a.npz", shared["cap"], ambient=shared["cap"].ambient[:, :10])
    reads = []
    real = np.lib.format.read_array
    monkeypatch.setattr(np.lib.format, "read_array",
                        lambda fh, *a, **k: reads.append(fh) or real(fh, *a, **k))
    with pytest.raises(CaptureError, match=r"ambient: expected shape \(2, 48, 64\)"):
        capture_mod.load_capture(p)
    assert reads == []


def test_object_dtype_is_refused_by_name(tmp_path, shared):
    p = npz_with(tmp_path / "o.npz", shared["cap"],
                 taps=np.array([{"a": 1}, None], dtype=object))
    with pytest.raises(CaptureError, match=r"taps: object \(pickled\) dtype"):
        load_capture(p)


def test_text_file_is_reported_as_not_a_capture(tmp_path):
    with pytest.raises(CaptureError) as e:
        load_capture(_text(tmp_path))
    assert "not a capture (.npz zip archive" in str(e.value)
    assert "pickle" not in str(e.value)


def test_a_good_capture_still_loads_exactly(tmp_path, shared):
    cap = shared["cap"]
    back = load_capture(shared["good"])
    assert np.array_equal(back.taps, cap.taps) and back.taps.dtype == np.float32
    assert np.array_equal(back.ambient, cap.ambient)
    assert back.meta["sigma_t"] == cap.meta["sigma_t"]
    multi = Capture(taps=np.stack([cap.taps] * 2), ambient=np.stack([cap.ambient] * 2),
                    angles_deg=cap.angles_deg, fmod_hz=np.array([40e6, 80e6]), K=cap.K,
                    light_offset_m=cap.light_offset_m, depth_gt=cap.depth_gt)
    m = load_capture(save_capture(tmp_path / "m.npz", multi))
    assert m.taps.shape == (2,) + cap.taps.shape and np.array_equal(m.depth_gt, cap.depth_gt,
                                                                    equal_nan=True)


# ------------------------------------------------------------------------------------------
# defect 2: a doubted k0 is not written; warnings on stderr; atomic writes with a backup
# ------------------------------------------------------------------------------------------
def test_k0_through_fog_is_refused_and_nothing_written(tmp_path, shared):
    out = tmp_path / "calibration.yaml"
    shutil.copy(DEFAULT_CALIBRATION, out)
    text = out.read_text()
    r = run(_k0(shared["good"]), tmp_path)
    assert r.returncode == 2, r.stdout + r.stderr
    assert "through fog" in r.stderr and "--force" in r.stderr
    assert "warning" not in r.stdout and "fog" not in r.stdout
    assert out.read_text() == text
    assert sorted(p.name for p in tmp_path.iterdir()) == ["calibration.yaml"]


def test_k0_doubts_fog_from_the_frames_alone(shared):
    """A capture through fog whose metadata does not say so (a real one) is doubted from its
    frames: parallel and cross give different |z|/s; a fog-free one is not."""
    import dataclasses
    from politof_node.calibration.k0 import calibrate_k0
    from politof_node.sim import simulate
    fog = dataclasses.replace(shared["cap"], meta={})
    r = calibrate_k0([fog], load_calibration())
    assert len(r.doubts) == 1 and "scattered light" in r.doubts[0], r.doubts
    clear = simulate(scene=0, fog="none", width=64, height=48, seed=1)
    r = calibrate_k0([clear], load_calibration())
    assert r.doubts == [] and abs(r.details["k0"] - 0.71) < 0.003


def test_k0_forced_writes_keeps_the_previous_file_and_warns_on_stderr(tmp_path, shared):
    out = tmp_path / "calibration.yaml"
    shutil.copy(DEFAULT_CALIBRATION, out)
    text = out.read_text()
    r = run(_k0(shared["good"], "--force"), tmp_path)
    assert r.returncode == 0, r.stderr
    assert "through fog" in r.stderr and "fog" not in r.stdout
    assert f"wrote {out.name}" in r.stdout or f"wrote {out}" in r.stdout
    backup = tmp_path / ("calibration.yaml" + BACKUP_SUFFIX)
    assert backup.read_text() == text
    assert load_calibration(out).k0 != load_calibration(backup).k0
    assert sorted(p.name for p in tmp_path.iterdir()) == ["calibration.yaml",
                                                          "calibration.yaml" + BACKUP_SUFFIX]


def test_save_calibration_is_atomic_and_keeps_the_previous_file(tmp_path, monkeypatch):
    p = save_calibration(tmp_path / "cal.yaml", Calibration(k0=0.70))
    assert not (tmp_path / ("cal.yaml" + BACKUP_SUFFIX)).exists()
    first = p.read_text()
    save_calibration(p, Calibration(k0=0.72))
    assert (tmp_path / ("cal.yaml" + BACKUP_SUFFIX)).read_text() == first
    assert load_calibration(p).k0 == 0.72
    # a failure while replacing leaves the file as it was and no temporary file behind
    second = p.read_text()

    def fail(*a):
        raise OSError(28, "No space left on device")
    monkeypatch.setattr(os, "replace", fail)
    with pytest.raises(OSError):
        save_calibration(p, Calibration(k0=0.5))
    assert p.read_text() == second
    assert sorted(x.name for x in tmp_path.iterdir()) == ["cal.yaml", "cal.yaml" + BACKUP_SUFFIX]


def test_replace_file_fsyncs_before_the_rename(tmp_path, monkeypatch):
    order = []
    real_fsync, real_replace = os.fsync, os.replace
    monkeypatch.setattr(os, "fsync", lambda fd: order.append("fsync") or real_fsync(fd))
    monkeypatch.setattr(os, "replace", lambda a, b: order.append("replace") or real_replace(a, b))
    replace_file(tmp_path / "x.yaml", "k0: 0.7\n")
    assert order[:2] == ["fsync", "replace"]
    assert (tmp_path / "x.yaml").read_text() == "k0: 0.7\n"


def test_config_errors_name_the_file_once(tmp_path):
    for load, p in ((load_calibration, tmp_path / "absent.yaml"),
                    (load_settings, (tmp_path / "d.yaml").mkdir() or tmp_path / "d.yaml")):
        with pytest.raises(ConfigError) as e:
            load(p)
        assert str(e.value).count(str(p)) == 1, str(e.value)


# ------------------------------------------------------------------------------------------
# defect 7: the stage's move bound, in the command and in the driver
# ------------------------------------------------------------------------------------------
def test_stage_move_1e308_is_refused_by_the_command(tmp_path):
    r = run(["stage", "move", "1e308"], tmp_path)
    assert r.returncode == 2 and "moved" not in r.stdout, r.stdout + r.stderr
    assert "outside the allowed [-360, 360] deg" in r.stderr


def test_stage_driver_refuses_moves_beyond_its_bound():
    from politof_node.devices.errors import LimitError
    from politof_node.devices.registry import open_stage
    from politof_node.devices.stage import MAX_MOVE_DEG
    with open_stage("sim://stage?world=badinput&time_scale=50") as st:
        st.home()
        emu = st.emulator
        for bad in (1e308, float("inf"), float("nan"), -MAX_MOVE_DEG - 1.0):
            with pytest.raises(LimitError, match="deg|number"):
                st.move_to(bad)
            assert not emu.is_moving()
        assert st.status().position_deg == pytest.approx(0.0, abs=0.1)
        assert st.move_to(370.0) == pytest.approx(10.0, abs=0.1)    # within the bound
