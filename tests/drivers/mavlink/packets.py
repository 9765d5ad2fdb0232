"""Test helpers: real MAVLink packets built with pymavlink's generated encoder."""

from __future__ import annotations

import time
from typing import Any

from navkf.drivers.mavlink import dialect
from navkf.drivers.mavlink.signing import signing_timestamp

G = 9.80665


class Sender:
    """A pymavlink encoder for one (system, component), optionally signing."""

    def __init__(
        self,
        system: int = 1,
        component: int = 1,
        *,
        key: bytes | None = None,
        link_id: int = 0,
        timestamp: int | None = None,
        mavlink1: bool = False,
    ) -> None:
        self.mav = dialect.MAVLink(None, srcSystem=system, srcComponent=component)
        self.mavlink1 = mavlink1
        if key is not None:
            self.mav.signing.secret_key = key
            self.mav.signing.sign_outgoing = True
            self.mav.signing.link_id = link_id
            self.mav.signing.timestamp = (
                signing_timestamp(time.time_ns()) if timestamp is None else timestamp
            )

    def pack(self, msg: Any) -> bytes:
        return bytes(msg.pack(self.mav, force_mavlink1=self.mavlink1))

    # -- the messages the mapper reads, with SI-friendly arguments -------------------------
    def heartbeat(self, autopilot: int = dialect.MAV_AUTOPILOT_ARDUPILOTMEGA) -> bytes:
        return self.pack(
            dialect.MAVLink_heartbeat_message(dialect.MAV_TYPE_QUADROTOR, autopilot, 0, 0, 4, 3)
        )

    def highres_imu(
        self, t_us: int, f_body: tuple[float, float, float], fields: int = 0b111111, imu: int = 0
    ) -> bytes:
        fx, fy, fz = f_body
        return self.pack(
            dialect.MAVLink_highres_imu_message(
                t_us, fx, fy, fz, 0, 0, 0, 0, 0, 0, 1013.0, 0, 0, 20.0, fields, imu
            )
        )

    def scaled_imu(self, t_ms: int, mg: tuple[int, int, int], which: str = "") -> bytes:
        cls = {
            "": dialect.MAVLink_scaled_imu_message,
            "2": dialect.MAVLink_scaled_imu2_message,
            "3": dialect.MAVLink_scaled_imu3_message,
        }[which]
        return self.pack(cls(t_ms, *mg, 0, 0, 0, 0, 0, 0, 0))

    def raw_imu(self, t_us: int, lsb: tuple[int, int, int]) -> bytes:
        return self.pack(dialect.MAVLink_raw_imu_message(t_us, *lsb, 0, 0, 0, 0, 0, 0, 0, 0))

    def attitude_quaternion(self, t_ms: int, q: tuple[float, float, float, float]) -> bytes:
        return self.pack(dialect.MAVLink_attitude_quaternion_message(t_ms, *q, 0, 0, 0, [0] * 4))

    def attitude(self, t_ms: int, roll: float, pitch: float, yaw: float) -> bytes:
        return self.pack(dialect.MAVLink_attitude_message(t_ms, roll, pitch, yaw, 0, 0, 0))

    def gps_raw_int(
        self,
        t_us: int,
        lat_deg: float,
        lon_deg: float,
        alt_m: float,
        *,
        fix: int = 3,
        h_acc_mm: int = 0,
        v_acc_mm: int = 0,
    ) -> bytes:
        return self.pack(
            dialect.MAVLink_gps_raw_int_message(
                t_us, fix, round(lat_deg * 1e7), round(lon_deg * 1e7), round(alt_m * 1000),
                100, 100, 0, 0, 10, 0, h_acc_mm, v_acc_mm, 0, 0, 0,
            )
        )  # fmt: skip

    def global_position_int(self, t_ms: int, lat_deg: float, lon_deg: float, alt_m: float) -> bytes:
        return self.pack(
            dialect.MAVLink_global_position_int_message(
                t_ms, round(lat_deg * 1e7), round(lon_deg * 1e7), round(alt_m * 1000), 0, 0, 0, 0, 0
            )
        )

    def local_position_ned(self, t_ms: int, x: float, y: float, z: float) -> bytes:
        return self.pack(dialect.MAVLink_local_position_ned_message(t_ms, x, y, z, 0, 0, 0))

    def odometry(
        self, t_us: int, xyz: tuple[float, float, float], cov: list[float], frame: int = 1
    ) -> bytes:
        return self.pack(
            dialect.MAVLink_odometry_message(
                t_us, frame, 12, *xyz, [1, 0, 0, 0], 0, 0, 0, 0, 0, 0, cov,
                [float("nan")] + [0] * 20, 0, 0, 100,
            )
        )  # fmt: skip

    def vision_position_estimate(
        self, t_us: int, xyz: tuple[float, float, float], cov: list[float]
    ) -> bytes:
        return self.pack(
            dialect.MAVLink_vision_position_estimate_message(t_us, *xyz, 0, 0, 0, cov, 0)
        )

    def gps_input(
        self,
        t_us: int,
        lat_deg: float,
        lon_deg: float,
        alt_m: float,
        *,
        ignore: int = 0,
        h_acc: float = 0.0,
        v_acc: float = 0.0,
        fix: int = 3,
    ) -> bytes:
        return self.pack(
            dialect.MAVLink_gps_input_message(
                t_us, 0, ignore, 0, 0, fix, round(lat_deg * 1e7), round(lon_deg * 1e7), alt_m,
                1.0, 1.0, 0, 0, 0, 0, h_acc, v_acc, 10, 0,
            )
        )  # fmt: skip


def decode(packet: bytes) -> Any:
    """The pymavlink message of one packet (the mapper's input)."""
    return dialect.MAVLink(None).decode(bytearray(packet))
