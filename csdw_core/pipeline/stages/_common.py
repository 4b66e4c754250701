"""Helpers shared by the dataset stages (calibrate, score, labels, diagnostics)."""

from __future__ import annotations

from pathlib import Path

from csdw_core.calibration_model import Calibration
from csdw_core.channels import PairedChannels
from csdw_core.errors import ChannelMapError


def check_channels(calib: Calibration, channels: PairedChannels, root: Path) -> None:
    """Refuse a calibration whose channels are not the dataset's paired channels."""
    if list(calib.names) != list(channels.names):
        raise ChannelMapError(
            f"the calibration's channels {calib.names} are not the dataset's paired channels "
            f"{channels.names}: use the channel map used to calibrate",
            file=root,
            field="channels",
        )
