"""Fast DDS facts the package relies on (no rclpy): the deep-buffer XML profile that every
node of a graph gets, and the shared-memory files Fast DDS leaves in ``/dev/shm``.

- :func:`write_fastdds_profile`: deep shared-memory port queues, so that a listener stalled
  for a moment does not make the transport drop samples (measured here: a dropped sample
  of a reliable topic is re-sent only after the writer's next heartbeat, and every later
  sample of that writer waits for it; one topic then arrives 0.25-0.6 s late).
  Two discovery and reliability periods are shortened, each measured here: participants
  announce themselves every 0.25 s (Fast DDS: 3 s; 7 of 30 node starts were found
  1.2-2.2 s late, at the next announcement, none of 30 with 0.25 s; a bringup's last
  connection came 2-3.5 s after its nodes were ready, now 0.4-0.5 s), and the
  ``/diagnostics`` writers (the topic's own profile) heartbeat every 0.1 s (3 s: a node's
  final status waited up to the 2 s bound for its acknowledgement, stopping a graph 2 s
  later); the data topics keep Fast DDS's writer timing.
- :func:`process_profile`: the same profile for this process's own first participant.
- :func:`clean_shm`, :func:`shm_owned_by`, :func:`leaked_shm`: the port, segment, lock and
  mutex files of participants that died without removing them; only unlocked, unmapped
  files are removed, so a live peer is never disturbed.
"""
from __future__ import annotations

import contextlib
import fcntl
import os
import re
import time
from typing import Iterable

from .contract import FASTDDS_PROFILE_ENV

__all__ = ['gid_pid', 'gid_of_process', 'FASTDDS_PROFILE_ENV', 'FASTDDS_PROFILE_XML',
           'write_fastdds_profile',
           'process_profile', 'own_profile_wanted', 'SHM_DIR', 'domain_shm_ports', 'shm_files_of',
           'shm_owned_by', 'shm_mapped', 'leaked_shm', 'clean_shm', 'leftover_candidates']

#: where Fast DDS keeps its shared-memory transport files on Linux
SHM_DIR = '/dev/shm'
_PORT_RE = re.compile(r'^fastrtps_port(\d{1,5})$')
_SEGMENT_RE = re.compile(r'^fastrtps_[0-9a-z]{16}$')


def domain_shm_ports(domain_id: int) -> range:
    """The RTPS port range of ``domain_id`` (7400 + 250·id, 250 ports): Fast DDS names its
    shared-memory port files after these (``/dev/shm/fastrtps_port<N>``)."""
    base = 7400 + 250 * int(domain_id)
    return range(base, base + 250)


def shm_files_of(pid: int) -> set[str]:
    """Names of the Fast DDS shared-memory files (in /dev/shm) that process ``pid`` maps."""
    names: set[str] = set()
    try:
        with open(f'/proc/{pid}/maps', encoding='utf-8', errors='replace') as maps:
            for line in maps:
                start = line.find('/dev/shm/fastrtps_')
                if start >= 0:
                    path = line[start:].rstrip('\n').removesuffix(' (deleted)')
                    names.add(os.path.basename(path))
    except OSError:
        pass
    return names


def shm_owned_by(pids: Iterable[int]) -> dict[int, set[str]]:
    """The Fast DDS shared-memory files that each of ``pids`` owns, ``{pid: names}``.

    A Fast DDS participant holds an ``flock`` on ``<file>_el`` (or ``_sl``) of every
    segment and port it created, as long as it lives; ``/proc/locks`` names the holder.
    (Mapping a file is not owning it: readers map the writers' segments.)
    """
    wanted = {int(pid) for pid in pids}
    owned: dict[int, set[str]] = {pid: set() for pid in wanted}
    if not wanted:
        return owned
    try:
        shm_dev = os.stat(SHM_DIR).st_dev
        inodes = {entry.inode(): entry.name for entry in os.scandir(SHM_DIR)
                  if entry.name.startswith('fastrtps_')
                  and entry.name.endswith(('_el', '_sl'))}
        with open('/proc/locks', encoding='ascii', errors='replace') as locks:
            lines = locks.read().splitlines()
    except OSError:
        return owned
    major, minor = os.major(shm_dev), os.minor(shm_dev)
    for line in lines:
        fields = line.split()
        if len(fields) < 6 or fields[1] != 'FLOCK' or '->' in fields:
            continue
        try:
            pid = int(fields[4])
            dev_major, dev_minor, inode = fields[5].split(':')
            same_dev = (int(dev_major, 16), int(dev_minor, 16)) == (major, minor)
            inode = int(inode)
        except ValueError:
            continue
        if pid in wanted and same_dev and inode in inodes:
            owned[pid].add(inodes[inode][:-3])
    return owned


def shm_mapped() -> set[str]:
    """Names of the Fast DDS shared-memory files that any live process maps now."""
    names: set[str] = set()
    try:
        pids = [entry for entry in os.listdir('/proc') if entry.isdigit()]
    except OSError:
        return names
    for pid in pids:
        names |= shm_files_of(int(pid))
    return names


def leaked_shm(names: Iterable[str]) -> list[str]:
    """Those of ``names`` still in /dev/shm although no live process holds their lock or
    maps them (a port file that a peer still maps is in use, not leaked)."""
    present = set(os.listdir(SHM_DIR)) if os.path.isdir(SHM_DIR) else set()
    mapped = shm_mapped()
    out = []
    for name in sorted(set(names)):
        if name not in present or name in mapped:
            continue
        base = os.path.join(SHM_DIR, name)
        if not any(_locked(f'{base}{suffix}') for suffix in ('_el', '_sl')):
            out.append(name)
    return out


def _locked(path: str) -> bool:
    """True if a live process holds the Fast DDS lock file ``path`` (flock), as
    ``fastdds shm clean`` checks it; a missing file counts as not locked."""
    try:
        fd = os.open(path, os.O_RDONLY | os.O_CLOEXEC)
    except OSError:
        return False
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        return True
    finally:
        os.close(fd)
    return False


def _remove(path: str) -> bool:
    try:
        os.remove(path)
        return True
    except OSError:
        return False


def leftover_candidates() -> set[str]:
    """The names of every Fast DDS port and segment file in /dev/shm (for
    :func:`clean_shm`, which removes only the unlocked, unmapped, old enough ones)."""
    try:
        names = os.listdir(SHM_DIR)
    except OSError:
        return set()
    return {n for n in names if _PORT_RE.match(n) or _SEGMENT_RE.match(n)}


def clean_shm(domain_id: int | None = None, segments: Iterable[str] = (),
              min_age: float = 1.0) -> list[str]:
    """Remove leaked (unlocked) Fast DDS shared-memory files; return the removed names.

    Only files that belong to us are touched: the port files of ``domain_id`` (which
    :class:`DomainLease` reserves for one test) and the files named in ``segments``
    (those our processes owned, see :func:`shm_owned_by`). A file is removed only when no
    live process holds its lock and it is older than ``min_age`` seconds, so a
    participant that is just starting is never disturbed. A port file that a live peer
    still maps is kept: a restarted listener reuses the port's name, and the peer would
    go on writing into the unlinked old file (its messages lost).
    """
    removed: list[str] = []
    now = time.time()

    def old_enough(path: str) -> bool:
        try:
            return now - os.stat(path).st_mtime >= min_age
        except OSError:
            return False

    try:
        names = set(os.listdir(SHM_DIR))
    except OSError:
        return removed
    ports = domain_shm_ports(domain_id) if domain_id is not None else range(0)
    mapped = shm_mapped()
    for name in sorted(names):
        match = _PORT_RE.match(name)
        if match and int(match.group(1)) in ports:
            base = os.path.join(SHM_DIR, name)
            locks = [f'{base}_el', f'{base}_sl']
            if any(_locked(lock) for lock in locks) or not old_enough(base) \
                    or name in mapped:
                continue
            for path in [base, *locks, os.path.join(SHM_DIR, f'sem.{name}_mutex')]:
                if _remove(path):
                    removed.append(os.path.basename(path))
    for name in sorted(set(segments)):
        if not (_SEGMENT_RE.match(name) or _PORT_RE.match(name)) or name not in names:
            continue
        base = os.path.join(SHM_DIR, name)
        locks = [f'{base}_el', f'{base}_sl']
        if any(_locked(lock) for lock in locks) or not old_enough(base) \
                or (_PORT_RE.match(name) and name in mapped):
            continue
        mutex = [os.path.join(SHM_DIR, f'sem.{name}_mutex')] if _PORT_RE.match(name) else []
        for path in [base, *locks, *mutex]:
            if _remove(path):
                removed.append(os.path.basename(path))
    return removed


FASTDDS_PROFILE_XML = """<?xml version="1.0" encoding="UTF-8" ?>
<!-- piezo_force_control: deep shared-memory buffers for kHz-rate topics; participants
     announced every 0.25 s; /diagnostics acknowledged within 0.1 s (fastdds.py) -->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <transport_descriptors>
    <transport_descriptor>
      <transport_id>pfc_shm_deep</transport_id>
      <type>SHM</type>
      <segment_size>4194304</segment_size>
      <port_queue_capacity>16384</port_queue_capacity>
    </transport_descriptor>
    <transport_descriptor>
      <transport_id>pfc_udpv4</transport_id>
      <type>UDPv4</type>
    </transport_descriptor>
  </transport_descriptors>
  <participant profile_name="pfc_deep_shm" is_default_profile="true">
    <rtps>
      <userTransports>
        <transport_id>pfc_shm_deep</transport_id>
        <transport_id>pfc_udpv4</transport_id>
      </userTransports>
      <useBuiltinTransports>false</useBuiltinTransports>
      <builtin>
        <discovery_config>
          <leaseAnnouncement><sec>0</sec><nanosec>250000000</nanosec></leaseAnnouncement>
        </discovery_config>
      </builtin>
    </rtps>
  </participant>
  <data_writer profile_name="/diagnostics">
    <times>
      <heartbeatPeriod><sec>0</sec><nanosec>100000000</nanosec></heartbeatPeriod>
    </times>
  </data_writer>
</profiles>
"""


def write_fastdds_profile(path: str | os.PathLike) -> str:
    """Write :data:`FASTDDS_PROFILE_XML` to ``path`` (for ``FASTRTPS_DEFAULT_PROFILES_FILE``
    of other node processes, e.g. in bringup); returns the path."""
    path = os.fspath(path)
    with open(path, 'w', encoding='utf-8') as stream:
        stream.write(FASTDDS_PROFILE_XML)
    return path


@contextlib.contextmanager
def process_profile(path: str | os.PathLike):
    """Within the block, ``FASTRTPS_DEFAULT_PROFILES_FILE`` names ``path`` (unless the user
    configures Fast DDS, :func:`own_profile_wanted`); restored after. Fast DDS reads it
    once, at the process's first participant: one created in the block (bringup's probe,
    when ``piezo-force bringup`` runs) discovers the graph as its nodes do; a later one
    changes nothing."""
    if not own_profile_wanted():
        yield
        return
    os.environ[FASTDDS_PROFILE_ENV] = os.fspath(path)
    try:
        yield
    finally:
        os.environ.pop(FASTDDS_PROFILE_ENV, None)


def own_profile_wanted() -> bool:
    """True unless the user configures Fast DDS (env or DEFAULT_FASTRTPS_PROFILES.xml) or
    runs another rmw."""
    if os.environ.get(FASTDDS_PROFILE_ENV) or os.environ.get('FASTDDS_DEFAULT_PROFILES_FILE'):
        return False
    if os.path.exists('DEFAULT_FASTRTPS_PROFILES.xml'):
        return False
    return os.environ.get('RMW_IMPLEMENTATION', 'rmw_fastrtps_cpp').startswith('rmw_fastrtps')


#: the vendor id at the start of an eProsima Fast DDS GUID
_FASTDDS_VENDOR = b'\x01\x0f'


def gid_pid(gid: bytes) -> int | None:
    """The PID of the process that owns the endpoint ``gid``, when the GID says it.

    A Fast DDS GUID prefix holds the low 16 bits of its process's PID (bytes 4-5, little
    endian); the PID returned is the one live process on this machine with those low bits
    (exact where ``pid_max`` is 32768, Linux's default), else None (another vendor's GID,
    a process gone or on another host, or several candidates)."""
    gid = bytes(gid)
    if len(gid) < 6 or gid[:2] != _FASTDDS_VENDOR:
        return None
    low = int.from_bytes(gid[4:6], 'little')
    try:
        pids = [int(name) for name in os.listdir('/proc') if name.isdigit()]
    except OSError:
        return None
    found = [pid for pid in pids if pid & 0xFFFF == low]
    return found[0] if len(found) == 1 else None


def gid_of_process(pid: int):
    """``mine(gid)``: whether the endpoint ``gid`` may be process ``pid``'s (a Fast DDS
    GID with the low 16 bits of ``pid``, or another vendor's, which cannot be told)."""
    low = (int(pid) & 0xFFFF).to_bytes(2, 'little')

    def mine(gid: bytes) -> bool:
        gid = bytes(gid)
        return gid[:2] != _FASTDDS_VENDOR or gid[4:6] == low
    return mine


def domain_in_use(domain_id: int) -> bool:
    """True if some participant on this host has (or leaked) a SHM port of this domain."""
    try:
        names = os.listdir(SHM_DIR)
    except OSError:
        return False
    ports = domain_shm_ports(domain_id)
    for name in names:
        match = _PORT_RE.match(name)
        if match and int(match.group(1)) in ports:
            return True
    return False
