"""Embedded copies of the ROS 2 Jazzy .msg definitions the bag writer needs.

Used only when the package share directories (``AMENT_PREFIX_PATH``, ``sys.prefix/share``)
do not hold the .msg file, so that bags always carry a full ros2msg schema. Texts are
byte-identical copies of common_interfaces / rcl_interfaces 5.3.6 (Apache-2.0); hashes
are their RIHS01 type-description hashes from the matching .json files.
"""

#: ``pkg/msg/Name`` -> (.msg text, RIHS01 hash)
EMBEDDED = {
    'std_msgs/msg/Float64': (
        '# This was originally provided as an example message.\n'
        '# It is deprecated as of Foxy\n'
        '# It is recommended to create your own semantically meaningful message.\n'
        '# However if you would like to continue using this please use the equivalent in example_msgs.\n'
        '\n'
        'float64 data\n',
        'RIHS01_705ba9c3d1a09df43737eb67095534de36fd426c0587779bda2bc51fe790182a'),
    'std_msgs/msg/Header': (
        '# Standard metadata for higher-level stamped data types.\n'
        '# This is generally used to communicate timestamped data\n'
        '# in a particular coordinate frame.\n'
        '\n'
        '# Two-integer timestamp that is expressed as seconds and nanoseconds.\n'
        'builtin_interfaces/Time stamp\n'
        '\n'
        '# Transform frame with which this data is associated.\n'
        'string frame_id\n',
        'RIHS01_f49fb3ae2cf070f793645ff749683ac6b06203e41c891e17701b1cb597ce6a01'),
    'std_msgs/msg/Float32': (
        '# This was originally provided as an example message.\n'
        '# It is deprecated as of Foxy\n'
        '# It is recommended to create your own semantically meaningful message.\n'
        '# However if you would like to continue using this please use the equivalent in example_msgs.\n'
        '\n'
        'float32 data\n',
        'RIHS01_7170d3d8f841f7be3172ce5f4f59f3a4d7f63b0447e8b33327601ad64d83d6e2'),
    'std_msgs/msg/Bool': (
        '# This was originally provided as an example message.\n'
        '# It is deprecated as of Foxy\n'
        '# It is recommended to create your own semantically meaningful message.\n'
        '# However if you would like to continue using this please use the equivalent in example_msgs.\n'
        '\n'
        'bool data\n',
        'RIHS01_feb91e995ff9ebd09c0cb3d2aed18b11077585839fb5db80193b62d74528f6c9'),
    'std_msgs/msg/String': (
        '# This was originally provided as an example message.\n'
        '# It is deprecated as of Foxy\n'
        '# It is recommended to create your own semantically meaningful message.\n'
        '# However if you would like to continue using this please use the equivalent in example_msgs.\n'
        '\n'
        'string data\n',
        'RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18'),
    'std_msgs/msg/Int32': (
        '# This was originally provided as an example message.\n'
        '# It is deprecated as of Foxy\n'
        '# It is recommended to create your own semantically meaningful message.\n'
        '# However if you would like to continue using this please use the equivalent in example_msgs.\n'
        '\n'
        'int32 data\n',
        'RIHS01_b6578ded3c58c626cfe8d1a6fb6e04f706f97e9f03d2727c9ff4e74b1cef0deb'),
    'std_msgs/msg/Int64': (
        '# This was originally provided as an example message.\n'
        '# It is deprecated as of Foxy\n'
        '# It is recommended to create your own semantically meaningful message.\n'
        '# However if you would like to continue using this please use the equivalent in example_msgs.\n'
        '\n'
        'int64 data\n',
        'RIHS01_8cd1048c2f186b6bd9a92472dc1ce51723c0833a221e2b7aecfff111774f4b49'),
    'std_msgs/msg/Empty': (
        '',
        'RIHS01_20b625256f32d5dbc0d04fee44f43c41e51c70d3502f84b4a08e7a9c26a96312'),
    'geometry_msgs/msg/WrenchStamped': (
        '# A wrench with reference coordinate frame and timestamp\n'
        '\n'
        'std_msgs/Header header\n'
        'Wrench wrench\n',
        'RIHS01_8dc3deaf06b2ab281f9f9a742a8961c328ca7cec16e3fd6586d3a5c83fa78f77'),
    'geometry_msgs/msg/Wrench': (
        '# This represents force in free space, separated into its linear and angular parts.\n'
        '\n'
        'Vector3  force\n'
        'Vector3  torque\n',
        'RIHS01_018e8519d57c16adbe97c9fe1460ef21fec7e31bc541de3d653a35895677ce52'),
    'geometry_msgs/msg/Vector3': (
        '# This represents a vector in free space.\n'
        '\n'
        '# This is semantically different than a point.\n'
        '# A vector is always anchored at the origin.\n'
        '# When a transform is applied to a vector, only the rotational component is applied.\n'
        '\n'
        'float64 x\n'
        'float64 y\n'
        'float64 z\n',
        'RIHS01_cc12fe83e4c02719f1ce8070bfd14aecd40f75a96696a67a2a1f37f7dbb0765d'),
    'rosgraph_msgs/msg/Clock': (
        '# This message communicates the current time.\n'
        '#\n'
        '# For more information, see https://design.ros2.org/articles/clock_and_time.html.\n'
        'builtin_interfaces/Time clock\n',
        'RIHS01_692f7a66e93a3c83e71765d033b60349ba68023a8c689a79e48078bcb5c58564'),
    'builtin_interfaces/msg/Time': (
        '# This message communicates ROS Time defined here:\n'
        '# https://design.ros2.org/articles/clock_and_time.html\n'
        '\n'
        '# The seconds component, valid over all int32 values.\n'
        'int32 sec\n'
        '\n'
        '# The nanoseconds component, valid in the range [0, 1e9), to be added to the seconds component. \n'
        '# e.g.\n'
        '# The time -1.7 seconds is represented as {sec: -2, nanosec: 3e8}\n'
        '# The time 1.7 seconds is represented as {sec: 1, nanosec: 7e8}\n'
        'uint32 nanosec\n',
        'RIHS01_b106235e25a4c5ed35098aa0a61a3ee9c9b18d197f398b0e4206cea9acf9c197'),
    'builtin_interfaces/msg/Duration': (
        '# Duration defines a period between two time points.\n'
        '# Messages of this datatype are of ROS Time following this design:\n'
        '# https://design.ros2.org/articles/clock_and_time.html\n'
        '\n'
        '# The seconds component, valid over all int32 values.\n'
        'int32 sec\n'
        '\n'
        '# The nanoseconds component, valid in the range [0, 1e9), to be added to the seconds component. \n'
        '# e.g.\n'
        '# The duration -1.7 seconds is represented as {sec: -2, nanosec: 3e8}\n'
        '# The duration 1.7 seconds is represented as {sec: 1, nanosec: 7e8}\n'
        'uint32 nanosec\n',
        'RIHS01_e8d009f659816f758b75334ee1a9ca5b5c0b859843261f14c7f937349599d93b'),
    'diagnostic_msgs/msg/DiagnosticArray': (
        '# This message is used to send diagnostic information about the state of the robot.\n'
        'std_msgs/Header header # for timestamp\n'
        'DiagnosticStatus[] status # an array of components being reported on\n',
        'RIHS01_5a8a36efb05fb25070fa0fb3810290c0e6cd4862b54a8fb975a1ee8dc55a333e'),
    'diagnostic_msgs/msg/DiagnosticStatus': (
        '# This message holds the status of an individual component of the robot.\n'
        '\n'
        '# Possible levels of operations.\n'
        'byte OK=0\n'
        'byte WARN=1\n'
        'byte ERROR=2\n'
        'byte STALE=3\n'
        '\n'
        '# Level of operation enumerated above.\n'
        'byte level\n'
        '# A description of the test/component reporting.\n'
        'string name\n'
        '# A description of the status.\n'
        'string message\n'
        '# A hardware unique string.\n'
        'string hardware_id\n'
        '# An array of values associated with the status.\n'
        'KeyValue[] values\n'
        '\n',
        'RIHS01_b0e3e692ea2d54a8af2f4ef1930e81556a2db55216b771f8a7d2724ed47bf0e4'),
    'diagnostic_msgs/msg/KeyValue': (
        '# What to label this value when viewing.\n'
        'string key\n'
        '# A value to track over time.\n'
        'string value\n',
        'RIHS01_d68081eaa540288c5440753baecef0c4e16e81a5f78ad68902ded5100413bb42'),
}
