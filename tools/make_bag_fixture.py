#!/usr/bin/env python3
"""Writes tests/fixtures/rosbags_small/: a tiny ROS 2 bag (MCAP storage) made by the independent
`rosbags` library (pip install rosbags), and expected.json with what a reader must find in it.

tests/bag.rs replays it with tinynav's CDR decoder and MCAP reader and compares every frame with
expected.json: stamps, RGB bytes (rgb8, bgr8, a padded row step, rgba8), depth (16UC1 mm, a
big-endian 16UC1, 32FC1 m), the camera intrinsics and the odometry pose. One RGB frame has an
unsupported encoding and one has no depth partner: both must be reported as skipped.

Usage: python3 tools/make_bag_fixture.py
"""
import json
import shutil
from pathlib import Path

import numpy as np
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore

ROOT = Path(__file__).resolve().parent.parent
OUT = ROOT / "tests" / "fixtures" / "rosbags_small"
W, H = 20, 12
T0 = 1_700_000_000_000_000_000


def main():
    ts = get_typestore(Stores.ROS2_HUMBLE)
    T = ts.types
    Time = T["builtin_interfaces/msg/Time"]
    Header = T["std_msgs/msg/Header"]
    Image = T["sensor_msgs/msg/Image"]
    CameraInfo = T["sensor_msgs/msg/CameraInfo"]
    Roi = T["sensor_msgs/msg/RegionOfInterest"]
    Odometry = T["nav_msgs/msg/Odometry"]
    Pwc = T["geometry_msgs/msg/PoseWithCovariance"]
    Twc = T["geometry_msgs/msg/TwistWithCovariance"]
    Pose = T["geometry_msgs/msg/Pose"]
    Point = T["geometry_msgs/msg/Point"]
    Quat = T["geometry_msgs/msg/Quaternion"]
    Twist = T["geometry_msgs/msg/Twist"]
    Vec3 = T["geometry_msgs/msg/Vector3"]

    def header(ns, frame):
        return Header(stamp=Time(sec=ns // 10**9, nanosec=ns % 10**9), frame_id=frame)

    rng = np.random.default_rng(7)
    if OUT.exists():
        shutil.rmtree(OUT)
    expected = {"width": W, "height": H, "frames": [], "skipped_rgb_stamps": []}
    with Writer(OUT, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        c_rgb = w.add_connection("/camera/color/image_raw", Image.__msgtype__, typestore=ts)
        c_dep = w.add_connection("/camera/depth/image_rect_raw", Image.__msgtype__, typestore=ts)
        c_inf = w.add_connection("/camera/color/camera_info", CameraInfo.__msgtype__, typestore=ts)
        c_odo = w.add_connection("/odom", Odometry.__msgtype__, typestore=ts)
        k = np.array([18.5, 0, 9.75, 0, 17.25, 6.5, 0, 0, 1], dtype=np.float64)
        info = CameraInfo(
            header=header(T0, "camera_color_optical_frame"), height=H, width=W,
            distortion_model="plumb_bob", d=np.zeros(5), k=k, r=np.eye(3).ravel(),
            p=np.array([18.5, 0, 9.75, 0, 0, 17.25, 6.5, 0, 0, 0, 1, 0], dtype=np.float64),
            binning_x=0, binning_y=0,
            roi=Roi(x_offset=0, y_offset=0, height=0, width=0, do_rectify=False))
        w.write(c_inf, T0, ts.serialize_cdr(info, CameraInfo.__msgtype__))
        expected["intrinsics"] = {"fx": 18.5, "fy": 17.25, "cx": 9.75, "cy": 6.5}
        # Odometry at 20 Hz: x = 0.5 t, yaw = 0.2 t.
        for i in range(14):
            ns = T0 + i * 50_000_000
            t = i * 0.05
            yaw = 0.2 * t
            odo = Odometry(
                header=header(ns, "odom"), child_frame_id="base_link",
                pose=Pwc(pose=Pose(position=Point(x=0.5 * t, y=0.1, z=0.0),
                                   orientation=Quat(x=0.0, y=0.0, z=np.sin(yaw / 2), w=np.cos(yaw / 2))),
                         covariance=np.zeros(36)),
                twist=Twc(twist=Twist(linear=Vec3(x=0.5, y=0.0, z=0.0), angular=Vec3(x=0.0, y=0.0, z=0.2)),
                          covariance=np.zeros(36)))
            w.write(c_odo, ns, ts.serialize_cdr(odo, Odometry.__msgtype__))
        encodings = ["rgb8", "bgr8", "rgb8", "rgba8", "yuv422", "rgb8"]
        for f, enc in enumerate(encodings):
            ns = T0 + f * 100_000_000 + 3_000_000
            rgb = rng.integers(0, 256, size=(H, W, 3), dtype=np.uint8)
            if enc == "rgb8":
                step = W * 3 + (4 if f == 2 else 0)  # frame 2: padded rows
                rows = np.zeros((H, step), dtype=np.uint8)
                rows[:, : W * 3] = rgb.reshape(H, W * 3)
                data = rows.ravel()
            elif enc == "bgr8":
                step, data = W * 3, rgb[:, :, ::-1].copy().ravel()
            elif enc == "rgba8":
                a = np.full((H, W, 1), 200, dtype=np.uint8)
                step, data = W * 4, np.concatenate([rgb, a], axis=2).ravel()
            else:
                step, data = W * 2, rng.integers(0, 256, size=H * W * 2, dtype=np.uint8)
            img = Image(header=header(ns, "camera_color_optical_frame"), height=H, width=W,
                        encoding=enc, is_bigendian=0, step=step, data=data)
            w.write(c_rgb, ns, ts.serialize_cdr(img, Image.__msgtype__))
            if f == 5:
                expected["skipped_rgb_stamps"].append(ns)  # no depth partner
                continue
            dns = ns + 5_000_000
            mm = rng.integers(0, 6000, size=(H, W), dtype=np.uint16)
            mm[0, 0] = 0  # no reading
            if f == 2:
                metres = (mm.astype(np.float32) / 1000.0)
                metres[1, 1] = np.nan
                dimg = Image(header=header(dns, "camera_color_optical_frame"), height=H, width=W,
                             encoding="32FC1", is_bigendian=0, step=W * 4,
                             data=metres.view(np.uint8).ravel())
                depth = metres
            elif f == 3:
                dimg = Image(header=header(dns, "camera_color_optical_frame"), height=H, width=W,
                             encoding="16UC1", is_bigendian=1, step=W * 2,
                             data=mm.astype(">u2").view(np.uint8).ravel())
                depth = mm.astype(np.float32) * np.float32(1e-3)
            else:
                dimg = Image(header=header(dns, "camera_color_optical_frame"), height=H, width=W,
                             encoding="16UC1", is_bigendian=0, step=W * 2,
                             data=mm.astype("<u2").view(np.uint8).ravel())
                depth = mm.astype(np.float32) * np.float32(1e-3)
            w.write(c_dep, dns, ts.serialize_cdr(dimg, Image.__msgtype__))
            if enc == "yuv422":
                expected["skipped_rgb_stamps"].append(ns)  # unsupported encoding
                continue
            t = (ns - T0) / 1e9
            # Nearest odometry sample (20 Hz grid).
            i = round(t / 0.05)
            to = i * 0.05
            expected["frames"].append({
                "stamp_ns": ns, "depth_stamp_ns": dns, "encoding": enc,
                "rgb_hex": rgb.tobytes().hex(),
                "depth_sum": float(np.nansum(depth.astype(np.float64))),
                "depth_nan": int(np.isnan(depth).sum()),
                "depth_first": [float(x) for x in depth.ravel()[:4]],
                "odom": {"x": 0.5 * to, "y": 0.1, "yaw": 0.2 * to, "v": 0.5, "w": 0.2},
            })
    (OUT / "expected.json").write_text(json.dumps(expected, indent=1) + "\n")
    print(f"wrote {OUT} ({sum(p.stat().st_size for p in OUT.iterdir())} bytes)")


if __name__ == "__main__":
    main()
