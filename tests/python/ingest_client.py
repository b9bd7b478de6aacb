"""A Python client of nirf.v1.Ingest, built with grpcio-tools from proto/ at run time.

Opens a scan, uploads the frame payloads of a directory (files sorted by name, each already
encoded as nirf-taps/1) in 64 KiB chunks, lists them, commits with the digest, and prints one
JSON object with what the server answered. Used by tests/python_ingest.rs.
"""

import argparse
import hashlib
import json
import os
import sys
import tempfile

import grpc
from grpc_tools import protoc


def generated(proto_root):
    out = tempfile.mkdtemp(prefix="nirf-grpc-")
    rc = protoc.main([
        "protoc",
        f"-I{proto_root}",
        f"--python_out={out}",
        f"--grpc_python_out={out}",
        os.path.join(proto_root, "nirf", "v1", "ingest.proto"),
    ])
    if rc != 0:
        sys.exit(f"protoc failed with {rc}")
    sys.path.insert(0, out)
    from nirf.v1 import ingest_pb2, ingest_pb2_grpc  # noqa: E402

    return ingest_pb2, ingest_pb2_grpc


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--port", required=True)
    ap.add_argument("--token", required=True)
    ap.add_argument("--frames", required=True)
    ap.add_argument("--proto", required=True)
    ap.add_argument("--key", default="python-sweep")
    a = ap.parse_args()
    pb, rpc = generated(a.proto)
    stub = rpc.IngestStub(grpc.insecure_channel(f"127.0.0.1:{a.port}"))
    md = [("authorization", f"Bearer {a.token}")]
    sensor = pb.SensorInfo(model="nimbus3d", width=352, height=286, modulation_hz=20e6,
                           full_scale=4095, fov_deg=66.0)
    opened = stub.OpenScan(pb.OpenScanRequest(idempotency_key=a.key, sensor=sensor), metadata=md)
    files = sorted(os.listdir(a.frames))
    payloads = [open(os.path.join(a.frames, f), "rb").read() for f in files]
    sums = [hashlib.sha256(p).hexdigest() for p in payloads]

    def chunks():
        for i, data in enumerate(payloads):
            pieces = [data[j:j + 65536] for j in range(0, len(data), 65536)]
            for k, piece in enumerate(pieces):
                first, last = k == 0, k == len(pieces) - 1
                yield pb.FrameChunk(
                    scan_id=opened.scan_id, frame_index=i, time_s=i / 30.0 if first else 0.0,
                    codec="nirf-taps/1" if first else "", frame_size=len(data) if first else 0,
                    data=piece, last=last, sha256=sums[i] if last else "")

    uploaded = stub.UploadFrames(chunks(), metadata=md)
    listed = stub.ListFrames(pb.ListFramesRequest(scan_id=opened.scan_id), metadata=md)
    digest = hashlib.sha256("".join(s + "\n" for s in sums).encode()).hexdigest()
    committed = stub.CommitScan(pb.CommitScanRequest(scan_id=opened.scan_id,
                                                     expected_frames=len(payloads), digest=digest),
                                metadata=md)
    status = stub.ScanStatus(pb.ScanStatusRequest(scan_id=opened.scan_id), metadata=md)
    try:
        stub.ScanStatus(pb.ScanStatusRequest(scan_id=opened.scan_id),
                        metadata=[("authorization", "Bearer nirf_wrong")])
        bad_token = "OK"
    except grpc.RpcError as e:
        bad_token = e.code().name
    print(json.dumps({
        "scan_id": opened.scan_id,
        "created": opened.created,
        "stored": uploaded.stored,
        "refused": uploaded.refused,
        "listed": list(listed.frame_indices),
        "sha256": sums,
        "job_id": committed.job_id,
        "job_created": committed.created,
        "state": status.state,
        "frames_stored": status.frames_stored,
        "bad_token": bad_token,
    }))


if __name__ == "__main__":
    main()
