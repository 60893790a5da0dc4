#!/usr/bin/env python3
"""Reads a folder of EPIC-KITCHENS-style 100DOH detections with Python's own
pickle and protobuf, the way the real EPIC tools do, and prints what it
found as JSON (one object: video id -> frames), for the tests to compare.

The message classes are built from a descriptor written here from the
published schema (package model.detections), independently of the Rust side.

usage: check_epic.py DETECTIONS_ROOT
"""
import json
import pathlib
import pickle
import sys

from google.protobuf import descriptor_pb2, descriptor_pool
from google.protobuf import message_factory

F = descriptor_pb2.FieldDescriptorProto


def build():
    fd = descriptor_pb2.FileDescriptorProto(name="detections.proto", package="model.detections", syntax="proto3")

    def msg(name, fields):
        m = fd.message_type.add(name=name)
        for fname, num, ftype, label, tname in fields:
            f = m.field.add(name=fname, number=num, type=ftype, label=label)
            if tname:
                f.type_name = ".model.detections." + tname

    def enum(name, values):
        e = fd.enum_type.add(name=name)
        for vname, num in values:
            e.value.add(name=vname, number=num)

    opt, rep = F.LABEL_OPTIONAL, F.LABEL_REPEATED
    enum("HandSide", [("LEFT", 0), ("RIGHT", 1)])
    enum("HandState", [("NO_CONTACT", 0), ("SELF_CONTACT", 1), ("ANOTHER_PERSON", 2),
                       ("PORTABLE_OBJECT", 3), ("STATIONARY_OBJECT", 4)])
    msg("BBox", [(n, i + 1, F.TYPE_FLOAT, opt, None) for i, n in enumerate(["left", "top", "right", "bottom"])])
    msg("FloatVector", [("x", 1, F.TYPE_FLOAT, opt, None), ("y", 2, F.TYPE_FLOAT, opt, None)])
    msg("HandDetection", [("bbox", 1, F.TYPE_MESSAGE, opt, "BBox"), ("score", 2, F.TYPE_FLOAT, opt, None),
                          ("state", 3, F.TYPE_ENUM, opt, "HandState"),
                          ("object_offset", 4, F.TYPE_MESSAGE, opt, "FloatVector"),
                          ("side", 5, F.TYPE_ENUM, opt, "HandSide")])
    msg("ObjectDetection", [("bbox", 1, F.TYPE_MESSAGE, opt, "BBox"), ("score", 2, F.TYPE_FLOAT, opt, None)])
    msg("Detections", [("video_id", 1, F.TYPE_STRING, opt, None), ("frame_number", 2, F.TYPE_INT32, opt, None),
                       ("hands", 3, F.TYPE_MESSAGE, rep, "HandDetection"),
                       ("objects", 4, F.TYPE_MESSAGE, rep, "ObjectDetection")])
    pool = descriptor_pool.DescriptorPool()
    pool.Add(fd)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName("model.detections.Detections"))


def box(b):
    return [b.left, b.top, b.right, b.bottom]


def main(root):
    Detections = build()
    out = {}
    for pkl in sorted(pathlib.Path(root).glob("P*/P*_*.pkl")):
        with open(pkl, "rb") as f:
            entries = pickle.load(f)
        if not isinstance(entries, list) or not all(isinstance(e, bytes) for e in entries):
            raise SystemExit(f"{pkl}: not a list of bytes")
        frames = []
        for i, raw in enumerate(entries):
            d = Detections()
            d.ParseFromString(raw)
            if d.frame_number != i + 1:
                raise SystemExit(f"{pkl}: entry {i} is frame {d.frame_number}")
            frames.append({
                "video_id": d.video_id,
                "frame_number": d.frame_number,
                "hands": [{"bbox": box(h.bbox), "score": h.score, "state": h.state, "side": h.side,
                           "offset": [h.object_offset.x, h.object_offset.y]} for h in d.hands],
                "objects": [{"bbox": box(o.bbox), "score": o.score} for o in d.objects],
            })
        out[pkl.stem] = frames
    json.dump(out, sys.stdout)


if __name__ == "__main__":
    main(sys.argv[1])
