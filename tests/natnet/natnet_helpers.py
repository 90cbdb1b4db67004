"""Helpers shared by the NatNet tests (data location, decoded → encoder-scene conversion)."""

from __future__ import annotations

import json
from functools import cache
from pathlib import Path
from typing import Any

import pytest

from drivers.natnet.messages import FrameOfData, RigidBody
from sim_backends.natnet_server import EncLabeledMarker, EncRigidBody, SceneFrame

#: ``shared/`` sits beside the repository (CI clones it there).
DATA_DIR = Path(__file__).resolve().parents[2].parent / "shared" / "data" / "natnet"

needs_data = pytest.mark.skipif(
    not (DATA_DIR / "expected_values.json").is_file(),
    reason=f"NatNet captures not found at {DATA_DIR} (clone shared/ beside the repository)",
)


def data(rel: str) -> bytes:
    return (DATA_DIR / rel).read_bytes()


@cache
def expected() -> dict[str, Any]:
    files: dict[str, Any] = json.loads((DATA_DIR / "expected_values.json").read_text())["files"]
    return files


def _enc_rb(rb: RigidBody) -> EncRigidBody:
    return EncRigidBody(
        rb.id,
        rb.pos_m,
        rb.quat_xyzw,
        rb.mean_error_m,
        params=rb.params,
        markers=tuple((m.pos_m, m.id or 0, m.size_m or 0.0) for m in rb.markers),
    )


def scene_from_frame(f: FrameOfData) -> SceneFrame:
    """The encoder scene that should reproduce a decoded frame byte for byte."""
    return SceneFrame(
        frame_number=f.frame_number,
        rigid_bodies=tuple(_enc_rb(r) for r in f.rigid_bodies),
        marker_sets=tuple((m.name, m.positions_m) for m in f.marker_sets),
        other_markers=f.other_markers_m,
        skeletons=tuple((s.id, tuple(_enc_rb(b) for b in s.bones)) for s in f.skeletons),
        labeled_markers=tuple(
            EncLabeledMarker(lm.model_id, lm.marker_id, lm.pos_m, lm.size_m, lm.params, lm.residual_m)
            for lm in f.labeled_markers
        ),
        force_plates=tuple((a.id, a.channels) for a in f.force_plates),
        devices=tuple((a.id, a.channels) for a in f.devices),
        legacy_latency=f.legacy_latency_s or 0.0,
        timecode=f.timecode,
        timecode_subframe=f.timecode_subframe,
        timestamp=f.timestamp_s or 0.0,
        mid_exposure_ticks=f.camera_mid_exposure_ticks or 0,
        data_received_ticks=f.camera_data_received_ticks or 0,
        transmit_ticks=f.transmit_ticks or 0,
        precision_timestamp=(
            (f.precision_timestamp_secs, f.precision_timestamp_frac)
            if f.precision_timestamp_secs is not None and f.precision_timestamp_frac is not None
            else None
        ),
        extra_params=f.params,
    )
