"""Regenerate the corrupted traces of ``tests/corpus/bad_traces/`` and the files the bad scenarios refer to.

    python tests/corpus/make_bad_traces.py

Each file starts from one valid trace (M = 2 followers, N_t = 2, 3 slots, written by ``write_trace``) and
breaks one thing; ``expected.toml`` says what ``swarm check`` must report for it.  The arrays come from a
fixed seed, so a rerun writes the same files.
"""
from __future__ import annotations

import io
import json
import pickle
import sys
import zipfile
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent.parent))

from swarm_scenario.draws import SLOT_STREAMS, SeededDraws  # noqa: E402
from swarm_scenario.trace import FORMAT, VERSION, write_trace  # noqa: E402

M, N_T, SLOTS = 2, 2, 3


def valid_arrays() -> dict[str, np.ndarray]:
    d = SeededDraws(11, M, N_T)
    md = d.model()
    meta = {"format": FORMAT, "version": VERSION, "scenario": "corpus", "seed": 11, "followers": M, "n_t": N_T,
            "slots": SLOTS, "status": "completed", "source": "make_bad_traces.py"}
    arrays = {"meta_json": np.array(json.dumps(meta, sort_keys=True)), "a_raw": md.a_raw, "b_raw": md.b_raw,
              "x0": np.full((M, 9), 0.5), "r0": np.full((M, 9), 1.0)}
    for name in SLOT_STREAMS:
        arrays[name] = np.stack([d.take(name, t) for t in range(SLOTS)])
    return arrays


def npz_bytes(arrays: dict, **kw) -> bytes:
    buf = io.BytesIO()
    np.savez(buf, **arrays, **kw)
    return buf.getvalue()


def meta(arrays, **change):
    m = json.loads(str(arrays["meta_json"][()]))
    m.update(change)
    return np.array(json.dumps(m))


def variants(a: dict) -> dict[str, bytes]:
    good = npz_bytes(a)
    out = {}

    def w(name, **change):
        b = dict(a)
        for k, v in change.items():
            if v is None:
                del b[k]
            else:
                b[k] = v
        out[name] = npz_bytes(b)

    out["truncated_half.npz"] = good[:len(good) // 2]
    out["truncated_tail.npz"] = good[:-40]
    out["not_a_zip.npz"] = b"this is a text file, not a trace\n"
    out["empty.npz"] = b""
    w("missing_fading.npz", fading=None)
    w("unknown_array.npz", bogus=np.zeros(3))
    w("a_raw_wrong_shape.npz", a_raw=a["a_raw"][:, :, :8])
    w("a_raw_two_dimensional.npz", a_raw=a["a_raw"][0])
    w("fading_wrong_rank.npz", fading=a["fading"][..., 0])
    w("channel_noise_fewer_slots.npz", channel_noise=a["channel_noise"][:2])
    w("zero_slots.npz", **{n: a[n][:0] for n in SLOT_STREAMS})
    w("x0_float32.npz", x0=a["x0"].astype(np.float32))
    w("plant_noise_int64.npz", plant_noise=a["plant_noise"].astype(np.int64))
    pn = a["pilot_noise"].copy()
    pn[1, 0, 3, 1] = np.nan
    w("pilot_noise_nan.npz", pilot_noise=pn)
    b = a["b_raw"].copy()
    b[1, 2, 2] = np.inf
    w("b_raw_inf.npz", b_raw=b)
    lu = a["loss_uniform"].copy()
    lu[2, 1, 0] = 1.5
    w("loss_uniform_above_one.npz", loss_uniform=lu)
    w("meta_not_json.npz", meta_json=np.array("{format: swarm-trace"))
    w("meta_wrong_format.npz", meta_json=meta(a, format="other-trace"))
    w("meta_wrong_version.npz", meta_json=meta(a, version=2))
    w("meta_not_an_object.npz", meta_json=np.array("[1, 2, 3]"))
    buf = io.BytesIO()
    np.savez(buf, **{k: v for k, v in a.items() if k != "x0"}, x0=np.array([{"evil": 1}], dtype=object))
    out["pickled_object_array.npz"] = buf.getvalue()
    corrupt = bytearray(good)
    at = good.index(b"fading.npy") + 200  # inside the fading member's data: the zip CRC no longer matches
    corrupt[at:at + 8] = b"\x00\xff" * 4
    out["corrupted_member.npz"] = bytes(corrupt)
    buf = io.BytesIO()
    np.save(buf, a["fading"])
    out["npy_not_npz.npz"] = buf.getvalue()
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as z:
        z.writestr(zipfile.ZipInfo("notes.txt", date_time=(1980, 1, 1, 0, 0, 0)), "a zip, but not of arrays")
    out["zip_of_text.npz"] = buf.getvalue()
    out["pickle_file.npz"] = pickle.dumps({"fading": [1, 2, 3]})
    return out


def main() -> None:
    a = valid_arrays()
    traces = HERE / "bad_traces"
    traces.mkdir(exist_ok=True)
    for name, data in variants(a).items():
        (traces / name).write_bytes(data)
    files = HERE / "files"
    files.mkdir(exist_ok=True)
    md = SeededDraws(11, M, N_T).model()
    write_trace(files / "good_m2_nt2_3slots.npz", md, a["x0"], a["r0"], {n: a[n] for n in SLOT_STREAMS},
                {"scenario": "corpus", "seed": 11, "followers": M, "n_t": N_T, "slots": SLOTS,
                 "status": "completed", "source": "make_bad_traces.py"})
    np.savez(files / "matrices_wrong_shape.npz", a_self=np.zeros((2, 9, 9)), a_next=np.zeros((2, 9, 8)),
             b=np.zeros((2, 9, 9)))
    np.savez(files / "matrices_missing_b.npz", a_self=np.zeros((2, 9, 9)), a_next=np.zeros((2, 9, 9)))
    (files / "not_a_pem.txt").write_text("this is not a certificate\n")
    (files / "looks_like_a_cert.pem").write_text("-----BEGIN CERTIFICATE-----\nMIIB\n-----END CERTIFICATE-----\n")
    (files / "credentials_bad_line.txt").write_text("leader:l3ader-pw\nfollowers\n")
    (files / "empty_password.txt").write_text("\n")
    print(f"wrote {len(list(traces.iterdir()))} files in {traces} and {len(list(files.iterdir()))} in {files}")


if __name__ == "__main__":
    main()
