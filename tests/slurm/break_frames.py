"""Makes the camera frames of one record undecodable while the record stays valid.

Usage: break_frames.py SHARD RECORD_INDEX

Every JPEG start-of-image marker (FF D8 FF) in the record's data is overwritten and the
record's data CRC is recomputed, so the record reads, decodes as a tf.train.Example and
plans like any other; only decoding its frames fails, during the build. That is the kind
of bad episode that makes an array task exit 1 ("finished, some episodes skipped").
"""
import struct
import sys

# CRC-32C (Castagnoli), reflected, as TFRecord uses it.
TABLE = []
for n in range(256):
    c = n
    for _ in range(8):
        c = (c >> 1) ^ 0x82F63B78 if c & 1 else c >> 1
    TABLE.append(c)


def crc32c(data: bytes) -> int:
    c = 0xFFFFFFFF
    for b in data:
        c = TABLE[(c ^ b) & 0xFF] ^ (c >> 8)
    return c ^ 0xFFFFFFFF


def masked(data: bytes) -> int:
    c = crc32c(data)
    return (((c >> 15) | (c << 17)) + 0xA282EAD8) & 0xFFFFFFFF


def main(path: str, index: int) -> None:
    buf = bytearray(open(path, "rb").read())
    at = 0
    for _ in range(index):
        (n,) = struct.unpack_from("<Q", buf, at)
        at += 8 + 4 + n + 4
    (n,) = struct.unpack_from("<Q", buf, at)
    start, end = at + 12, at + 12 + n
    data = bytes(buf[start:end])
    broken = data.replace(b"\xff\xd8\xff", b"\x00\x00\x00")
    if broken == data:
        sys.exit(f"{path}: record {index} holds no JPEG")
    buf[start:end] = broken
    struct.pack_into("<I", buf, end, masked(broken))
    open(path, "wb").write(buf)


if __name__ == "__main__":
    main(sys.argv[1], int(sys.argv[2]))
