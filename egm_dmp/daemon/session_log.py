"""Open the MCAP session log of a daemon run, with what is needed to read it later.

The log carries the configuration (as JSON), the command line, each arm's DMP (as
metadata and as an attachment) and the URDF, so that a session file can be inspected,
plotted or learned from without the files it was made with. :func:`close_session_log`
closes it.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import sys
from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any

from egm_dmp.config import Config
from egm_dmp.dmp.primitive import DmpParameters, to_dict

if TYPE_CHECKING:
    from egm_dmp.record.live import LiveSettings
    from egm_dmp.record.recorder import SessionRecorder

__all__ = ["close_session_log", "config_json", "live_settings", "open_session_log"]


def config_json(config: Config) -> str:
    """The whole configuration as one JSON object (sorted keys)."""

    def plain(value: Any) -> Any:
        if dataclasses.is_dataclass(value) and not isinstance(value, type):
            return {f.name: plain(getattr(value, f.name)) for f in dataclasses.fields(value)}
        if isinstance(value, dict):
            return {k: plain(v) for k, v in value.items()}
        if isinstance(value, tuple | list):
            return [plain(v) for v in value]
        return value

    return json.dumps(plain(config), default=str, sort_keys=True)


def open_session_log(
    config: Config,
    path: str,
    *,
    dmps: Mapping[str, DmpParameters | None] | None = None,
    extra: Mapping[str, str] | None = None,
    control_address: tuple[str, int] | None = None,
    ros_feed: tuple[str, int] | None = None,
) -> SessionRecorder:
    """A :class:`~egm_dmp.record.recorder.SessionRecorder` with config, DMPs and URDF attached.

    Args:
        config: The run's configuration (``recording`` sets flush interval and capacity).
        path: The ``.mcap`` file to write.
        dmps: The DMP each arm runs, stored as JSON; None stores the bytes of the
            files ``arms.<arm>.dmp`` names. An arm without a DMP gets nothing.
        extra: More metadata entries.
        control_address: The command channel's bound address, for the live view's
            services (None: ``[control] address``, unless it is "off" or port 0).
        ros_feed: Where the writer process forwards the records for the ROS 2 bridge.

    Raises:
        OSError: when a configured DMP file cannot be read.
    """
    import robot_description
    from egm_dmp.record.recorder import SessionRecorder

    metadata = {"config": config_json(config), "command": " ".join(sys.argv)}
    metadata.update(extra or {})
    attachments: list[tuple[str, str, bytes]] = [
        ("yumi.urdf", "application/xml", robot_description.urdf_text().encode())
    ]
    for name, arm in config.arms.items():
        if dmps is None:
            if not arm.dmp:
                continue
            data = Path(arm.dmp).read_bytes()
        else:
            params = dmps.get(name)
            if params is None:
                continue
            data = (json.dumps(to_dict(params), indent=1) + "\n").encode()
        metadata[f"dmp_{name}"] = data.decode("utf-8", "replace")
        attachments.append((f"dmp_{name}.json", "application/json", data))
    return SessionRecorder(
        path,
        metadata=metadata,
        attachments=attachments,
        flush_interval=config.recording.flush_interval,
        capacity=config.recording.capacity,
        live=live_settings(config, control_address),
        ros_feed=ros_feed,
    )


def close_session_log(recorder: SessionRecorder, path: str) -> Any:
    """Close a log :func:`open_session_log` opened; its final counts, also logged (INFO,
    ``kind`` ``"log"``, to the daemon's logger)."""
    stats = recorder.close()
    logging.getLogger("egm_dmp.daemon").info(
        "log %s: %d records written, %d dropped, %d lost%s",
        path,
        stats.written,
        stats.dropped,
        stats.lost,
        f", error: {stats.last_error}" if stats.last_error else "",
        extra={"kind": "log"},
    )
    return stats


def live_settings(
    config: Config, control_address: tuple[str, int] | None = None
) -> LiveSettings | None:
    """The writer's live view from ``[live]``, its services aimed at the command channel.

    None when ``live.address`` is empty. The services go to ``control_address``, the
    command channel's bound socket; without it, to ``[control] address``. With
    ``control.address = "off"`` (or port 0 and no bound address) the view offers no
    services.
    """
    from egm_dmp.record.live import LiveSettings

    live = config.live
    if not live.address:
        return None
    import robot_description

    control = getattr(config, "control", None)
    address = key = ""
    if control is not None and control.address != "off":
        if control_address is not None:
            address = f"{control_address[0]}:{control_address[1]}"
        elif control.port != 0:
            address = f"{control.host}:{control.port}"
        key = control.key_file if address else ""
    return LiveSettings(
        host=live.host,
        port=live.port,
        urdf=robot_description.urdf_text(),
        control_address=address,
        control_key=key,
    )
