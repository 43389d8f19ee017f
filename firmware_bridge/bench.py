"""Serial codec throughput: encode and decode rates, frame sizes, decoding against 1 Mbaud.

`fleet bench serial [--json]`. The stream is telemetry frames (the dominant traffic, MCU→host)
with varying fields. Decoding is measured three ways: fed in 4096-byte chunks (a reader that
fell behind, or a fast link: `decode_mb_s`, `decode_vs_1mbaud`), in frame-sized chunks of
one telemetry frame (`..._frame_chunks`), and one byte at a time (`..._byte_chunks`). The
link's reader asks for `in_waiting or 1` bytes, so on a slow UART it gets small chunks: the
frame- and byte-sized figures are the honest ones for that case.
"""

from __future__ import annotations

import argparse
import json
import time

ONE_MBAUD_BYTES_S = 100_000  # 1,000,000 baud at 8N1: 10 bits per byte


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--frames", type=int, default=20_000, help="frames per repetition")
    parser.add_argument("--repeat", type=int, default=5, help="repetitions; the best is kept")


def run(args: argparse.Namespace) -> int:
    from firmware_bridge.codec import StreamDecoder, encode
    from firmware_bridge.messages import SetWheelSpeeds, Telemetry
    from fleet.errors import FleetError

    if args.frames < 100 or args.repeat < 1:
        raise FleetError("--frames must be at least 100 and --repeat at least 1")
    messages = [
        Telemetry(
            mcu_time_us=i * 10_000,
            ticks_left=i * 37 - 5_000,
            ticks_right=-i * 41 + 123_456,
            gyro_x_rad_s=1e-3 * (i % 7),
            gyro_y_rad_s=-2e-3 * (i % 5),
            gyro_z_rad_s=0.3 + 1e-4 * i,
            accel_x_m_s2=0.05 * (i % 11),
            accel_y_m_s2=0.01,
            accel_z_m_s2=9.81,
            status=i % 3,
            last_command_seq=i % 256,
        )
        for i in range(args.frames)
    ]
    encode_s = []
    stream = b""
    for _ in range(args.repeat):
        t0 = time.perf_counter()
        frames = [encode(m, i & 0xFF) for i, m in enumerate(messages)]
        encode_s.append(time.perf_counter() - t0)
        stream = b"".join(frames)
    telemetry_frame_bytes = len(encode(messages[0], 0))

    def decode_rate_b_s(chunk_bytes: int, stream: bytes) -> float:
        chunks = [stream[k : k + chunk_bytes] for k in range(0, len(stream), chunk_bytes)]
        decode_s = []
        for _ in range(args.repeat):
            decoder = StreamDecoder()
            t0 = time.perf_counter()
            got = 0
            for chunk in chunks:
                got += len(decoder.feed(chunk))
            decode_s.append(time.perf_counter() - t0)
        expected = stream.count(0)
        if got != expected:
            raise FleetError(f"decoder lost frames: {got} of {expected}")
        return len(stream) / min(decode_s)

    decode_b_s = decode_rate_b_s(4096, stream)
    frame_chunks_b_s = decode_rate_b_s(telemetry_frame_bytes, stream)
    # One byte at a time is slow to run: a tenth of the stream gives the same rate.
    tenth = len(messages) // 10 * telemetry_frame_bytes  # every frame is this long
    byte_chunks_b_s = decode_rate_b_s(1, stream[:tenth])
    result = {
        "encode_mb_s": round(len(stream) / min(encode_s) / 1e6, 3),
        "decode_mb_s": round(decode_b_s / 1e6, 3),
        "command_frame_bytes": len(encode(SetWheelSpeeds(1.0, -1.0), 0)),
        "telemetry_frame_bytes": telemetry_frame_bytes,
        "decode_vs_1mbaud": round(decode_b_s / ONE_MBAUD_BYTES_S, 1),
        "decode_vs_1mbaud_frame_chunks": round(frame_chunks_b_s / ONE_MBAUD_BYTES_S, 1),
        "decode_vs_1mbaud_byte_chunks": round(byte_chunks_b_s / ONE_MBAUD_BYTES_S, 1),
    }
    if args.json:
        print(json.dumps(result))
        return 0
    print(f"serial codec, {args.frames} telemetry frames, best of {args.repeat}")
    labels = {
        "encode_mb_s": "encode (MB/s)",
        "decode_mb_s": "decode (MB/s)",
        "command_frame_bytes": "command frame (bytes on the wire)",
        "telemetry_frame_bytes": "telemetry frame (bytes on the wire)",
        "decode_vs_1mbaud": "decode rate / 1 Mbaud, 4096 B chunks (aim ≥ 100)",
        "decode_vs_1mbaud_frame_chunks": "  … fed one telemetry frame at a time",
        "decode_vs_1mbaud_byte_chunks": "  … fed one byte at a time",
    }
    for key, label in labels.items():
        print(f"  {label:<50} {result[key]:>10}")
    return 0
