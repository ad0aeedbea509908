"""Writes a rosbag2 recording with the `rosbags` package, as a third-party recorder would.

usage: write_bag.py MANIFEST OUT_DIR STORAGE   (STORAGE: sqlite3 or mcap)

MANIFEST is JSON: {"topics": {"color", "depth", "detections"}, "color_encoding": "rgb8" | "bgr8",
"depth_encoding": "16UC1" | "32FC1", "frames": [{"stamp_ns", "width", "height", "rgb", "depth",
"boxes": [{"id", "cx", "cy", "w", "h"}]}]} with "rgb" (3 bytes a pixel, RGB order) and "depth" (little-endian
uint16 millimetres) naming raw files.
"""

import json
import sys
from pathlib import Path

import numpy as np
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

VISION_MSGS = {
    'vision_msgs/msg/Point2D': 'float64 x\nfloat64 y\n',
    'vision_msgs/msg/Pose2D': 'vision_msgs/Point2D position\nfloat64 theta\n',
    'vision_msgs/msg/BoundingBox2D': 'vision_msgs/Pose2D center\nfloat64 size_x\nfloat64 size_y\n',
    'vision_msgs/msg/ObjectHypothesis': 'string class_id\nfloat64 score\n',
    'vision_msgs/msg/ObjectHypothesisWithPose': (
        'vision_msgs/ObjectHypothesis hypothesis\ngeometry_msgs/PoseWithCovariance pose\n'
    ),
    'vision_msgs/msg/Detection2D': (
        'std_msgs/Header header\nvision_msgs/ObjectHypothesisWithPose[] results\n'
        'vision_msgs/BoundingBox2D bbox\nstring id\n'
    ),
    'vision_msgs/msg/Detection2DArray': 'std_msgs/Header header\nvision_msgs/Detection2D[] detections\n',
}


def main() -> None:
    manifest_path, out_dir, storage = sys.argv[1], Path(sys.argv[2]), sys.argv[3]
    manifest = json.loads(Path(manifest_path).read_text())
    base = Path(manifest_path).parent
    store = get_typestore(Stores.ROS2_HUMBLE)
    types = {}
    for name, text in VISION_MSGS.items():
        types.update(get_types_from_msg(text, name))
    store.register(types)

    Time = store.types['builtin_interfaces/msg/Time']
    Header = store.types['std_msgs/msg/Header']
    Image = store.types['sensor_msgs/msg/Image']
    Point2D = store.types['vision_msgs/msg/Point2D']
    Pose2D = store.types['vision_msgs/msg/Pose2D']
    BoundingBox2D = store.types['vision_msgs/msg/BoundingBox2D']
    Detection2D = store.types['vision_msgs/msg/Detection2D']
    Detection2DArray = store.types['vision_msgs/msg/Detection2DArray']

    plugin = StoragePlugin.MCAP if storage == 'mcap' else StoragePlugin.SQLITE3
    topics = manifest['topics']
    colour_encoding = manifest['color_encoding']
    depth_encoding = manifest['depth_encoding']
    with Writer(out_dir, version=9, storage_plugin=plugin) as writer:
        colour = writer.add_connection(topics['color'], Image.__msgtype__, typestore=store)
        depth = writer.add_connection(topics['depth'], Image.__msgtype__, typestore=store)
        detections = writer.add_connection(
            topics['detections'], Detection2DArray.__msgtype__, typestore=store
        )
        for frame in manifest['frames']:
            stamp_ns = frame['stamp_ns']
            width, height = frame['width'], frame['height']
            header = Header(
                stamp=Time(sec=stamp_ns // 1_000_000_000, nanosec=stamp_ns % 1_000_000_000),
                frame_id='camera',
            )
            rgb = np.frombuffer((base / frame['rgb']).read_bytes(), dtype=np.uint8)
            if colour_encoding == 'bgr8':
                rgb = rgb.reshape(-1, 3)[:, ::-1].reshape(-1).copy()
            mm = np.frombuffer((base / frame['depth']).read_bytes(), dtype='<u2')
            if depth_encoding == '32FC1':
                metres = mm.astype('<f4') / 1000.0
                metres[mm == 0] = np.nan
                depth_data, depth_step = metres.view(np.uint8), width * 4
            else:
                depth_data, depth_step = mm.view(np.uint8), width * 2
            colour_msg = Image(
                header=header, height=height, width=width, encoding=colour_encoding,
                is_bigendian=0, step=width * 3, data=rgb,
            )
            depth_msg = Image(
                header=header, height=height, width=width, encoding=depth_encoding,
                is_bigendian=0, step=depth_step, data=np.ascontiguousarray(depth_data),
            )
            boxes = [
                Detection2D(
                    header=header,
                    results=[],
                    bbox=BoundingBox2D(
                        center=Pose2D(position=Point2D(x=b['cx'], y=b['cy']), theta=0.0),
                        size_x=b['w'], size_y=b['h'],
                    ),
                    id=b['id'],
                )
                for b in frame['boxes']
            ]
            detections_msg = Detection2DArray(header=header, detections=boxes)
            # Recorded as a driver delivers them: images first, the detector's answer a little later.
            writer.write(colour, stamp_ns, store.serialize_cdr(colour_msg, Image.__msgtype__))
            writer.write(depth, stamp_ns + 1_000_000, store.serialize_cdr(depth_msg, Image.__msgtype__))
            writer.write(
                detections, stamp_ns + 20_000_000,
                store.serialize_cdr(detections_msg, Detection2DArray.__msgtype__),
            )


if __name__ == '__main__':
    main()
