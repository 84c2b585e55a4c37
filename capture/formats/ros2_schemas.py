"""ROS 2 message definitions (ros2msg text, as rosbag2 stores them in MCAP) for the marker messages.

The nested types follow the top-level definition, each after a `====` separator line and a
`MSG: pkg/Type` line, which is how rosbag2 and `mcap_ros2.writer.Writer.register_msgdef` expect
a self-contained schema.

Sources (checked against the packages' own .msg files):
- mocap4r2_msgs/msg/Markers: `std_msgs/Header header`, `uint32 frame_number`,
  `mocap4r2_msgs/Marker[] markers`; mocap4r2_msgs/msg/Marker: `int8 id_type` (USE_NAME=0,
  USE_INDEX=1, USE_BOTH=2), `int32 marker_index`, `string marker_name`,
  `geometry_msgs/Point translation`. Positions are metres (the mocap4r2 marker visualiser puts
  `translation` straight into an RViz pose with a 14 mm sphere).
- vicon_bridge/msg/Markers (ethz-asl/vicon_bridge, and its ROS 2 ports): `Header header`,
  `uint32 frame_number`, `vicon_bridge/Marker[] markers`; vicon_bridge/msg/Marker:
  `string marker_name`, `string subject_name`, `string segment_name`,
  `geometry_msgs/Point translation`, `bool occluded` (newer versions add `float64 quality`).
  Positions are millimetres, as the Vicon DataStream SDK gives them.
"""

_SEP = "=" * 80

_HEADER = """\
MSG: std_msgs/Header
builtin_interfaces/Time stamp
string frame_id"""

_TIME = """\
MSG: builtin_interfaces/Time
int32 sec
uint32 nanosec"""

_POINT = """\
MSG: geometry_msgs/Point
float64 x
float64 y
float64 z"""

MOCAP4R2_MARKERS = "mocap4r2_msgs/msg/Markers"
MOCAP4R2_MARKERS_MSGDEF = "\n".join([
    "std_msgs/Header header",
    "uint32 frame_number",
    "mocap4r2_msgs/Marker[] markers",
    _SEP, _HEADER, _SEP, _TIME, _SEP,
    "MSG: mocap4r2_msgs/Marker",
    "int8 USE_NAME=0",
    "int8 USE_INDEX=1",
    "int8 USE_BOTH=2",
    "int8 id_type",
    "int32 marker_index",
    "string marker_name",
    "geometry_msgs/Point translation",
    _SEP, _POINT,
]) + "\n"

VICON_BRIDGE_MARKERS = "vicon_bridge/msg/Markers"
VICON_BRIDGE_MARKERS_MSGDEF = "\n".join([
    "std_msgs/Header header",
    "uint32 frame_number",
    "vicon_bridge/Marker[] markers",
    _SEP, _HEADER, _SEP, _TIME, _SEP,
    "MSG: vicon_bridge/Marker",
    "string marker_name",
    "string subject_name",
    "string segment_name",
    "geometry_msgs/Point translation",
    "bool occluded",
    _SEP, _POINT,
]) + "\n"

# vicon_receiver (ROS 2 Vicon receivers of the OPT4SMART/ros2-vicon-receiver family, `<namespace>/<subject>/markers`):
# MarkerPositions = header, frame_number, MarkerPosition[] markers; MarkerPosition = float32 x_trans, y_trans,
# z_trans (millimetres, as the DataStream SDK gives them), marker_name, subject_name, segment_name, bool occluded
VICON_RECEIVER_MARKERS = "vicon_receiver/msg/MarkerPositions"
VICON_RECEIVER_MARKERS_MSGDEF = "\n".join([
    "std_msgs/Header header",
    "uint32 frame_number",
    "vicon_receiver/MarkerPosition[] markers",
    _SEP, _HEADER, _SEP, _TIME, _SEP,
    "MSG: vicon_receiver/MarkerPosition",
    "float32 x_trans",
    "float32 y_trans",
    "float32 z_trans",
    "string marker_name",
    "string subject_name",
    "string segment_name",
    "bool occluded",
]) + "\n"

# The same message as ROS 1 (ethz-asl/vicon_bridge), as `mcap convert` stores a ROS 1 bag's schema
VICON_BRIDGE_MARKERS_ROS1 = "vicon_bridge/Markers"
VICON_BRIDGE_MARKERS_ROS1_MSGDEF = """\
Header header
uint32 frame_number # Vicon Frame Number
vicon_bridge/Marker[] markers # Array of Markers
================================================================================
MSG: std_msgs/Header
uint32 seq
time stamp
string frame_id
================================================================================
MSG: vicon_bridge/Marker
string marker_name
string subject_name
string segment_name
geometry_msgs/Point translation
bool occluded
================================================================================
MSG: geometry_msgs/Point
float64 x
float64 y
float64 z
"""

# sensor_msgs/msg/PointCloud2 (ROS 2 common_interfaces): header, height, width, PointField[] fields (name, offset,
# datatype INT8=1 .. FLOAT32=7, FLOAT64=8, count), is_bigendian, point_step, row_step, uint8[] data, is_dense;
# what ROS 2 Vicon bridges publish their unlabelled markers as (`/vicon/markers`), metres (REP 103)
POINTCLOUD2 = ("sensor_msgs/msg/PointCloud2", "sensor_msgs/PointCloud2")
POINTCLOUD2_MSGDEF = "\n".join([
    "std_msgs/Header header",
    "uint32 height",
    "uint32 width",
    "sensor_msgs/PointField[] fields",
    "bool is_bigendian",
    "uint32 point_step",
    "uint32 row_step",
    "uint8[] data",
    "bool is_dense",
    _SEP, _HEADER, _SEP, _TIME, _SEP,
    "MSG: sensor_msgs/PointField",
    "uint8 INT8=1",
    "uint8 UINT8=2",
    "uint8 INT16=3",
    "uint8 UINT16=4",
    "uint8 INT32=5",
    "uint8 UINT32=6",
    "uint8 FLOAT32=7",
    "uint8 FLOAT64=8",
    "string name",
    "uint32 offset",
    "uint8 datatype",
    "uint32 count",
]) + "\n"

# schema name -> reader family; older mocap4r2 releases called the package mocap_msgs
ROS2_MARKER_SCHEMAS = {
    MOCAP4R2_MARKERS: "mocap4r2",
    "mocap_msgs/msg/Markers": "mocap4r2",
    VICON_BRIDGE_MARKERS: "vicon_bridge",
    VICON_RECEIVER_MARKERS: "vicon_receiver",
    POINTCLOUD2[0]: "points",   # anonymous points: linked into `*N` trajectories when read
}
ROS1_MARKER_SCHEMAS = {VICON_BRIDGE_MARKERS_ROS1: "vicon_bridge"}
