"""Robustness: truncated, mutated and random datagrams raise NatNetDecodeError and nothing else.

The in-suite runs are sized to stay fast; ``python tests/natnet/test_decoder_fuzz.py 1000000`` runs the
large mutation campaign and prints its numbers (datagrams, outcomes, slowest decode).
"""

from __future__ import annotations

import random
import struct
import sys
import time
from collections.abc import Iterator

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from natnet_helpers import DATA_DIR, needs_data

from drivers.natnet.decoder import KNOWN_VERSIONS, NatNetDecodeError, decode_packet
from drivers.natnet.messages import NatNetVersion

REAL_FRAMES = [
    ("natnet-decode/frame-motive-1.5.0-001.bin", "2.5"),
    ("python-optirx/frame-motive-1.6b2-001.bin", "2.6"),
    ("natnet-decode/frame-motive-1.7.2-001.bin", "2.7"),
    ("natnet-decode/frame-motive-1.9.0-001.bin", "2.9"),
    ("python_natnet/mocapframe_packet_v3.bin", "3.0"),
    ("python_natnet/mocapframe_packet_occluded_v3.bin", "3.0"),
]
REAL_OTHER = [
    ("python_natnet/modeldef_packet_v3.bin", "3.0"),
    ("python_natnet/serverinfo_packet_v3.bin", "3.0"),
]


def synthetic_corpus() -> list[tuple[bytes, str]]:
    """SYNTHETIC 3.1 … 4.2 frames and descriptions from the emulator's encoder."""
    from test_decoder_synthetic import all_descriptions, full_scene

    from sim_backends.natnet_server import NatNetEncoder

    out = []
    for v in ("3.1", "4.0", "4.1", "4.2"):
        enc = NatNetEncoder(v)
        out.append((enc.frame(full_scene(v, precision=True)), v))
        descs = all_descriptions() if NatNetVersion.parse(v) >= NatNetVersion(4, 1) else all_descriptions()[:-1]
        out.append((enc.modeldef(descs), v))  # type: ignore[arg-type]
    return out


def real_corpus() -> list[tuple[bytes, str]]:
    return [((DATA_DIR / rel).read_bytes(), v) for rel, v in REAL_FRAMES + REAL_OTHER]


def _decode_or_error(blob: bytes, version: str | NatNetVersion) -> bool:
    """True if decoded, False if NatNetDecodeError; anything else propagates (and fails the test)."""
    try:
        decode_packet(blob, version, 1e7)
    except NatNetDecodeError:
        return False
    return True


def _with_length(blob: bytes) -> bytes:
    """Patch the header's nDataBytes to the actual length (so only the content is inconsistent)."""
    if len(blob) < 4:
        return blob
    return struct.pack("<HH", struct.unpack_from("<H", blob)[0], max(0, len(blob) - 4) & 0xFFFF) + blob[4:]


@needs_data
@pytest.mark.parametrize(("rel", "version"), REAL_FRAMES + REAL_OTHER)
def test_every_truncation_of_a_real_datagram_is_a_decode_error(rel: str, version: str) -> None:
    blob = (DATA_DIR / rel).read_bytes()
    assert _decode_or_error(blob, version)
    frame_like = blob[0] in (5, 7)  # frames and descriptions must be consumed exactly
    for cut in range(len(blob)):
        short = blob[:cut]
        if frame_like or cut < 4 + 264:  # server info accepts trailing bytes, never missing ones
            assert not _decode_or_error(short, version), cut
        if cut >= 4 and frame_like:
            # also with a header that agrees with the shortened length: the content is now incomplete
            assert not _decode_or_error(_with_length(short), version), cut


def test_every_truncation_of_synthetic_4x_datagrams_is_a_decode_error() -> None:
    for blob, version in synthetic_corpus():
        assert _decode_or_error(blob, version)
        for cut in range(len(blob)):
            assert not _decode_or_error(blob[:cut], version)
            if cut >= 4:
                assert not _decode_or_error(_with_length(blob[:cut]), version), (version, cut)


def mutations(corpus: list[tuple[bytes, str]], n: int, seed: int) -> Iterator[tuple[bytes, str | NatNetVersion]]:
    """Byte flips, random overwrites of 1–8 bytes, splices, duplications; sometimes another version."""
    rng = random.Random(seed)
    for _ in range(n):
        blob, version = corpus[rng.randrange(len(corpus))]
        b = bytearray(blob)
        op = rng.randrange(6)
        if op == 0:
            i = rng.randrange(len(b))
            b[i] ^= 1 << rng.randrange(8)
        elif op == 1:
            for _ in range(rng.randint(1, 8)):
                b[rng.randrange(len(b))] = rng.randrange(256)
        elif op == 2:  # overwrite an aligned int32 with an interesting value (counts, sizes)
            i = rng.randrange(max(1, len(b) - 4)) & ~3
            b[i : i + 4] = struct.pack("<i", rng.choice([0, 1, -1, 2, 255, 0x7FFFFFFF, -0x80000000, len(b)]))
        elif op == 3:
            i, j = sorted(rng.randrange(len(b)) for _ in range(2))
            del b[i:j]
        elif op == 4:
            i, j = sorted(rng.randrange(len(b)) for _ in range(2))
            b[j:j] = b[i:j]
        else:
            b = bytearray(rng.randbytes(rng.randrange(64)))
            b[0:2] = struct.pack("<H", rng.choice([1, 3, 5, 7, 12, 13]))
        if rng.random() < 0.5:
            b = bytearray(_with_length(bytes(b)))
        v: str | NatNetVersion = version if rng.random() < 0.8 else rng.choice(KNOWN_VERSIONS)
        yield bytes(b), v


def run_mutations(corpus: list[tuple[bytes, str]], n: int, seed: int = 1) -> dict[str, float]:
    ok = err = 0
    slowest = 0.0
    for blob, version in mutations(corpus, n, seed):
        t0 = time.perf_counter()
        if _decode_or_error(blob, version):
            ok += 1
        else:
            err += 1
        slowest = max(slowest, time.perf_counter() - t0)
    return {"datagrams": n, "decoded": ok, "decode_errors": err, "slowest_s": slowest}


@needs_data
def test_random_mutations_of_real_and_synthetic_datagrams_raise_only_decode_errors() -> None:
    res = run_mutations(real_corpus() + synthetic_corpus(), 30_000, seed=20241214)
    assert res["decoded"] + res["decode_errors"] == 30_000
    assert res["decode_errors"] > 1000 and res["decoded"] > 1000  # both outcomes are exercised
    assert res["slowest_s"] < 0.05  # no pathological input


@settings(max_examples=1000, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    msg_id=st.sampled_from([0, 1, 2, 3, 4, 5, 7, 8, 12, 13, 14, 100, 65535]),
    body=st.binary(max_size=400),
    version=st.sampled_from(KNOWN_VERSIONS),
    consistent=st.booleans(),
)
def test_hypothesis_random_datagrams(msg_id: int, body: bytes, version: NatNetVersion, consistent: bool) -> None:
    n = len(body) if consistent else (len(body) * 7 + 3) & 0xFFFF
    _decode_or_error(struct.pack("<HH", msg_id, n) + body, version)


@settings(max_examples=400, deadline=None)
@given(st.binary(max_size=12))
def test_hypothesis_tiny_datagrams(blob: bytes) -> None:
    for v in ("2.5", "3.0", "4.1"):
        _decode_or_error(blob, v)


if __name__ == "__main__":  # large campaign: python tests/natnet/test_decoder_fuzz.py 1000000
    count = int(sys.argv[1]) if len(sys.argv) > 1 else 1_000_000
    corpus = real_corpus() + synthetic_corpus()
    t0 = time.perf_counter()
    result = run_mutations(corpus, count, seed=int(sys.argv[2]) if len(sys.argv) > 2 else 1)
    result["wall_s"] = time.perf_counter() - t0
    import resource

    result["max_rss_mib"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(result)
