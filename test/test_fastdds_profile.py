"""The Fast DDS profile every node of a graph gets: what it sets, read back as Fast DDS
reads it (the XML, parsed here with the standard library, not with the package's code),
and how bringup's own process takes it."""
import os
import xml.etree.ElementTree as ET

import pytest

from piezo_force_control import contract
from piezo_force_control.fastdds import (FASTDDS_PROFILE_ENV, process_profile,
                                         write_fastdds_profile)

NS = {'p': 'http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles'}


def _seconds(element) -> float:
    return (float(element.find("p:sec", NS).text)
            + float(element.find("p:nanosec", NS).text) * 1e-9)


def test_profile_sets_deep_buffers_fast_announcements_and_prompt_final_statuses(tmp_path):
    root = ET.parse(write_fastdds_profile(tmp_path / 'profile.xml')).getroot()
    shm = root.find('p:transport_descriptors/p:transport_descriptor[p:type="SHM"]', NS)
    assert int(shm.find('p:port_queue_capacity', NS).text) >= 16384
    participant = root.find('p:participant', NS)
    assert participant.get('is_default_profile') == 'true'
    rtps = participant.find('p:rtps', NS)
    assert rtps.find('p:useBuiltinTransports', NS).text == 'false'
    transports = [t.text for t in rtps.findall('p:userTransports/p:transport_id', NS)]
    assert len(transports) == 2                 # shared memory and UDP, both declared
    # participants announced every 0.25 s (Fast DDS's default: 3 s)
    lease = rtps.find('p:builtin/p:discovery_config/p:leaseAnnouncement', NS)
    assert _seconds(lease) == pytest.approx(0.25)
    # the final status is acknowledged within a heartbeat: a writer profile named after
    # the topic (rmw_fastrtps picks a profile by the ROS topic name), no default writer
    # profile (the lockstep topics keep Fast DDS's timing)
    writers = root.findall('p:data_writer', NS)
    assert [w.get('profile_name') for w in writers] == [contract.DIAGNOSTICS.name]
    assert writers[0].get('is_default_profile') is None
    assert _seconds(writers[0].find('p:times/p:heartbeatPeriod', NS)) == pytest.approx(0.1)


def test_process_profile_is_scoped_and_leaves_a_users_profile_alone(tmp_path, monkeypatch):
    monkeypatch.delenv(FASTDDS_PROFILE_ENV, raising=False)
    monkeypatch.delenv('FASTDDS_DEFAULT_PROFILES_FILE', raising=False)
    monkeypatch.chdir(tmp_path)               # no DEFAULT_FASTRTPS_PROFILES.xml here
    ours = str(tmp_path / 'ours.xml')
    with process_profile(ours):
        assert os.environ[FASTDDS_PROFILE_ENV] == ours
    assert FASTDDS_PROFILE_ENV not in os.environ
    monkeypatch.setenv(FASTDDS_PROFILE_ENV, '/the/users.xml')
    with process_profile(ours):
        assert os.environ[FASTDDS_PROFILE_ENV] == '/the/users.xml'
    assert os.environ[FASTDDS_PROFILE_ENV] == '/the/users.xml'
