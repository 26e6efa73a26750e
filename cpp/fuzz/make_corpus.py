#!/usr/bin/python3
"""Writes the seed corpus of the fuzz targets (cpp/fuzz/corpus/<target>/): tiny files made here,
one per feature the parsers handle. Run from anywhere; the output is committed."""
import io
import json
import os
import zipfile

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))


def put(target, name, data):
    folder = os.path.join(HERE, "corpus", target)
    os.makedirs(folder, exist_ok=True)
    with open(os.path.join(folder, name), "wb") as f:
        f.write(data.encode() if isinstance(data, str) else data)


# ---- BVH ----
BVH = """HIERARCHY
ROOT hips
{
  OFFSET 0 0 0
  CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation
  JOINT spine
  {
    OFFSET 0 10 0
    CHANNELS 3 Zrotation Xrotation Yrotation
    End Site
    {
      OFFSET 0 5 0
    }
  }
  JOINT left leg
  {
    OFFSET 5 -2 0
    CHANNELS 6 Xposition Yposition Zposition Yrotation Xrotation Zrotation
    End Site
    {
      OFFSET 0 -40 0
    }
  }
}
MOTION
Frames: 2
Frame Time: 0.0333333
0 90 0 0 0 0 10 20 30 5 -2 0 1 2 3
1 91 0 5 0 0 11 21 31 5 -2 0 1e1 -2.5 3
"""
put("bvh", "three_joints.bvh", BVH)
put("bvh", "crlf.bvh", BVH.replace("\n", "\r\n"))
put("bvh", "no_frames.bvh", "HIERARCHY\nROOT a\n{\n\tOFFSET 0 0 0\n\tCHANNELS 0\n}\nMOTION\nFrames: 0\nFrame Time: 0.01\n")
put("bvh", "root_only.bvh", "hierarchy\nroot r {\n offset 1 2 3\n channels 3 xrotation yrotation zrotation\n}\n"
    "motion\nframes : 1\nframe time: 0.008333\n1 2 3")

# ---- ASF/AMC (ASF, a NUL byte, AMC) ----
ASF = """# tiny CMU-style skeleton
:version 1.10
:name tiny
:units
  mass 1.0
  length 0.45
  angle deg
:documentation
  made for the fuzzer
:root
   order TX TY TZ RX RY RZ
   axis XYZ
   position 0 0 0
   orientation 0 0 0
:bonedata
  begin
     id 1
     name lfemur
     direction 0 -1 0
     length 7
     axis 0 0 20 XYZ
    dof rx ry rz
    limits (-160.0 20.0)
           (-70.0 70.0)
           (-60.0 70.0)
  end
  begin
     id 2
     name ltibia
     direction 0 -1 0
     length 7
     axis 0 0 20  XYZ
    dof rx
    limits (-10.0 170.0)
  end
  begin
     id 3
     name head
     direction 0 1 0
     length 3
     axis 0 0 0 ZYX
  end
:hierarchy
  begin
    root lfemur head
    lfemur ltibia
  end
"""
AMC = """#!OML:ASF tiny.asf
:FULLY-SPECIFIED
:DEGREES
1
root 1 2 3 10 20 30
lfemur 1 2 3
ltibia 45
2
root 1.5 2 3 11 21 31
lfemur -1 -2 -3
ltibia 50
"""
put("asf_amc", "tiny.asf_amc", ASF + "\0" + AMC)
put("asf_amc", "tiny_crlf.asf_amc", (ASF + "\0" + AMC).replace("\n", "\r\n"))
put("asf_amc", "radians.asf_amc", ASF.replace("angle deg", "angle rad") + "\0" + ":RADIANS\n1\nroot 0 0 0 0 0 0\nlfemur 0 0 0\nltibia 1\n")
put("asf_amc", "asf_only.asf_amc", ASF)

# ---- npy / npz ----
def npz(arrays, compressed=False):
    buf = io.BytesIO()
    (np.savez_compressed if compressed else np.savez)(buf, **arrays)
    return buf.getvalue()


def npy(array):
    buf = io.BytesIO()
    np.save(buf, array)
    return buf.getvalue()


arrays = {
    "poses": np.arange(12, dtype=np.float32).reshape(2, 2, 3),
    "trans": np.array([[0.0, 1.0, 2.0]]),
    "fps": np.array(30.0),
    "format": np.array("vmdm.motion"),
    "labels": np.array(["walk", "run"]),
    "mask": np.array([True, False]),
    "ids": np.array([1, -2], dtype=np.int64),
}
put("npz", "stored.npz", npz(arrays))
put("npz", "deflated.npz", npz(arrays, compressed=True))
put("npz", "fortran_bigendian.npz", npz({"f": np.asfortranarray(np.arange(6, dtype=">i4").reshape(2, 3)),
                                          "s": np.array([b"ab", b"c"]), "u8": np.array([1, 2], dtype=np.uint16)}))
put("npz", "plain.npy", npy(np.arange(4, dtype="<f8")))
put("npz", "strings.npy", npy(np.array([["é", "ab"]])))
# a zip written by Python's zipfile with ZIP64 extra fields forced on
buf = io.BytesIO()
with zipfile.ZipFile(buf, "w", compression=zipfile.ZIP_DEFLATED, allowZip64=True) as z:
    with z.open("big.npy", "w", force_zip64=True) as f:
        f.write(npy(np.zeros(8, dtype=np.uint8)))
put("npz", "zip64.npz", buf.getvalue())
# numpy's savez with every ZIP64 record an archive over 4 GiB has (64-bit sizes and offsets in the
# central directory, the ZIP64 end record and its locator), forced on a small file by lowering
# zipfile's limits; tests/cpp/test_npz.cpp reads it too
limits = zipfile.ZIP64_LIMIT, zipfile.ZIP_FILECOUNT_LIMIT
zipfile.ZIP64_LIMIT, zipfile.ZIP_FILECOUNT_LIMIT = 0, 0
put("npz", "zip64_full.npz", npz({"poses": np.arange(6, dtype=np.float32).reshape(2, 3), "name": np.array("walk")}, compressed=True))
zipfile.ZIP64_LIMIT, zipfile.ZIP_FILECOUNT_LIMIT = limits
# `vmdm sample`'s own output (first_sample_motion): one well-formed, one with trans too short
samples = {"format": np.array("vmdm.samples"), "poses": np.zeros((2, 3, 22, 3), dtype=np.float32),
           "trans": np.zeros((2, 3, 3), dtype=np.float32), "fps": np.array(30.0)}
put("npz", "samples.npz", npz(samples))
put("npz", "samples_short_trans.npz", npz(dict(samples, trans=np.zeros(1, dtype=np.float32))))

# ---- retarget presets ----
put("retarget_preset", "generic.json", json.dumps({
    "name": "tiny", "description": "fuzz seed", "strip_prefix": "mixamorig:",
    "joints": {"pelvis": "Hips", "left_hip": "LeftUpLeg", "spine1": None, "head": "Head:end",
               "neck": {"between": ["Neck", "Head"], "t": 0.25}, "left_knee": {"between": ["A", "B"]}}}, indent=1))
put("retarget_preset", "minimal.json", '{"joints": {"pelvis": "root"}}')

# ---- checkpoint meta ----
meta = {"cond_dropout": 0.1, "format": "vmdm.checkpoint", "format_version": 2, "fps": 30.0,
        "label_fields": ["content", "style"], "loss_weighting": "paper",
        "net": {"dropout": 0.1, "feature_dim": 225, "ffn": 512, "heads": 4, "label_sizes": [2, 1],
                "latent": 256, "layers": 4, "max_frames": 1024},
        "objective": "x0", "representation": "rpmjr", "skeleton": "smpl24", "step": 15000,
        "train_config": {"batch": 64, "lr": 1e-4, "label_fields": []}, "window": 64,
        "vocabularies": [["walk", "run"], ["happy"]]}
put("model_meta", "labelled.json", json.dumps(meta))
meta1 = dict(meta, format_version=1, label_fields=[], vocabularies=[], skeleton="humanml22",
             objective="v", representation="jp", loss_weighting="min-snr",
             net=dict(meta["net"], label_sizes=[]))
del meta1["train_config"], meta1["step"]
put("model_meta", "unconditional_v1.json", json.dumps(meta1))

# ---- `vmdm serve` request bodies (serve_protocol.h: magic, identity, umask, argc, argv..., envc, env...) ----
def request(*fields):
    return b"".join(f.encode() + b"\0" for f in fields)


ARGV = ("vmdm", "sample", "--model", "m.pt", "--out", "o.npz")
put("serve_protocol", "sample.req", request("vmdm-serve-2", "2049:1234:5678:1.5", "22", str(len(ARGV)), *ARGV,
                                            "2", "HOME=/root", "OMP_NUM_THREADS=1"))
put("serve_protocol", "no_env.req", request("vmdm-serve-2", "", "77", "2", "vmdm", "sample", "0"))
put("serve_protocol", "negative_argc.req", request("vmdm-serve-2", "x", "22", "-2", "vmdm", "sample", "0"))
put("serve_protocol", "huge_envc.req", request("vmdm-serve-2", "x", "022", "2", "vmdm", "sample", str(2**64 - 1), "A=1"))
