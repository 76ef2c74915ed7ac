"""The daemon's sockets, bound as the configuration says: the arms' EGM channels, the
command channel and the Net F/T sensor's RDT client.

Each function names the configuration field at fault when a socket cannot be bound or
a host does not resolve (:class:`~egm_dmp.errors.AddressError`,
:class:`~egm_dmp.errors.ConfigError`).
"""

from __future__ import annotations

from collections.abc import Callable

from egm_dmp.config import ArmChannelConfig, Config, parse_address
from egm_dmp.egm.transport import Transport, UdpChannel, resolve_host
from egm_dmp.errors import AddressError, ConfigError, bind_error
from egm_dmp.remote.server import ControlServer
from egm_dmp.sensors.netft import NetFtClient
from egm_dmp.sensors.rdt import DEFAULT_PORT as RDT_PORT

__all__ = ["TransportFactory", "control_server", "netft_client", "udp_transport"]

#: Makes one arm's channel from its name and configuration.
TransportFactory = Callable[[str, ArmChannelConfig], Transport]


def control_server(config: Config) -> ControlServer:
    """The command channel's socket of ``[control]`` (bound; not for ``"off"``).

    Raises:
        ConfigError: a non-loopback address without a key.
        AddressError: the address cannot be bound (an :class:`OSError`), naming
            ``control.address``.
    """
    c = config.control
    try:
        return ControlServer(c.host, c.port, key=c.key, allow=c.allow)
    except OSError as exc:
        raise bind_error(exc, c.host, c.port, host_field=("control.address", c.address)) from None


def udp_transport(name: str, arm: ArmChannelConfig) -> UdpChannel:
    """The default transport: a bound :class:`UdpChannel` for ``arms.<name>``.

    Raises:
        AddressError: (an :class:`OSError`) when the port cannot be bound, naming
            ``arms.<name>.bind`` or ``arms.<name>.port``, or the robot host does not
            resolve, naming ``arms.<name>.robot``.
    """
    try:
        robot_ip = resolve_host(arm.robot_host)
    except OSError as exc:
        reason = exc.strerror or str(exc)
        raise AddressError(f"arms.{name}.robot", arm.robot, reason, exc.errno) from None
    try:
        return UdpChannel(
            name,
            arm.bind,
            arm.port,
            robot_host=robot_ip,
            robot_port=arm.robot_port,
            max_datagram=arm.max_datagram,
        )
    except OSError as exc:
        raise bind_error(
            exc,
            arm.bind,
            arm.port,
            host_field=(f"arms.{name}.bind", arm.bind),
            port_field=(f"arms.{name}.port", arm.port),
        ) from None


def netft_client(config: Config) -> NetFtClient:
    """The RDT client of ``[wrench.netft]`` and ``[wrench.sensor]`` (not yet started).

    Raises:
        ConfigError: the sensor's host does not resolve.
        AddressError: (an :class:`OSError`) the local socket cannot be bound, naming
            ``wrench.netft.bind`` or ``wrench.netft.local_port``.
    """
    wrench = config.wrench
    net, sensor = wrench.netft, wrench.sensor
    host, port = parse_address(net.address, "wrench.netft.address")
    try:
        return NetFtClient(
            host,
            counts_per_force=net.counts_per_force,
            counts_per_torque=net.counts_per_torque,
            port=RDT_PORT if port is None else port,
            bind=net.bind,
            local_port=net.local_port,
            force_limit=sensor.max_force,
            torque_limit=sensor.max_torque,
            stale_after=sensor.stale_after,
            restart_after=net.restart_after,
        )
    except ConfigError as exc:
        if exc.field == "host":  # the host of wrench.netft.address
            raise ConfigError("wrench.netft.address", net.address, exc.reason) from None
        raise ConfigError(f"wrench.netft.{exc.field}", exc.value, exc.reason) from None
    except OSError as exc:
        raise bind_error(
            exc,
            net.bind,
            net.local_port,
            host_field=("wrench.netft.bind", net.bind),
            port_field=("wrench.netft.local_port", net.local_port),
        ) from None
