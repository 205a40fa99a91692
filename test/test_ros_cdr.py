"""Serialized-message helpers of nodes._wire against rclpy's own (de)serialization."""
from __future__ import annotations

import pytest

pytestmark = pytest.mark.ros


@pytest.mark.parametrize('frame_id', ['', 'a', 'force_cantilever_tip', 'abcdefg', 'abcdefgh'])
def test_wrench_stamped_template_and_parser_match_rclpy(frame_id):
    from geometry_msgs.msg import WrenchStamped
    from rclpy.serialization import deserialize_message, serialize_message

    from piezo_force_control.nodes._wire import CdrTemplate, wrench_stamped_from_cdr

    def set_sec(m, v):
        m.header.stamp.sec = v

    def set_nanosec(m, v):
        m.header.stamp.nanosec = v

    def set_fx(m, v):
        m.wrench.force.x = v

    template = WrenchStamped()
    template.header.frame_id = frame_id
    template.wrench.torque.z = 4.0                      # constant fields stay as given
    cdr = CdrTemplate(template, {'sec': ('i', set_sec), 'nanosec': ('I', set_nanosec),
                                 'fx': ('d', set_fx)})
    for sec, nanosec, fx in ((0, 0, 0.0), (12, 999_999_999, -1.5e-3), (-3, 7, 8e-3)):
        data = cdr.pack(sec=sec, nanosec=nanosec, fx=fx)
        msg = deserialize_message(data, WrenchStamped)
        assert (msg.header.stamp.sec, msg.header.stamp.nanosec) == (sec, nanosec)
        assert msg.header.frame_id == frame_id
        assert msg.wrench.force.x == fx and msg.wrench.torque.z == 4.0
        assert wrench_stamped_from_cdr(data) == (sec, nanosec, frame_id,
                                                 (fx, 0.0, 0.0, 0.0, 0.0, 4.0))
        assert wrench_stamped_from_cdr(serialize_message(msg)) == \
            wrench_stamped_from_cdr(data)


def test_float64_and_clock_templates_match_rclpy():
    from rclpy.serialization import deserialize_message, serialize_message
    from rosgraph_msgs.msg import Clock
    from std_msgs.msg import Float64

    from piezo_force_control.nodes._wire import CdrTemplate, float64_from_cdr

    def set_data(m, v):
        m.data = v

    cdr = CdrTemplate(Float64(), {'data': ('d', set_data)})
    for value in (0.0, -31.25, 1e-300, float('inf')):
        data = cdr.pack(data=value)
        assert deserialize_message(data, Float64).data == value
        assert float64_from_cdr(data) == value
        assert float64_from_cdr(serialize_message(Float64(data=value))) == value

    def set_sec(m, v):
        m.clock.sec = v

    def set_nanosec(m, v):
        m.clock.nanosec = v

    clock = CdrTemplate(Clock(), {'sec': ('i', set_sec), 'nanosec': ('I', set_nanosec)})
    msg = deserialize_message(clock.pack(sec=5, nanosec=100_000), Clock)
    assert (msg.clock.sec, msg.clock.nanosec) == (5, 100_000)
    with pytest.raises(ValueError, match='field not found'):
        CdrTemplate(Float64(), {'data': ('d', lambda m, v: None)})   # setter does nothing
