"""Bag I/O without rclpy: rosbag2 directories (metadata.yaml + MCAP) as ROS 2 Jazzy writes them.

- :class:`BagWriter`: vectorized series writers and a streaming ``write_raw`` for the recorder
  (atomic ``.partial`` + rename, or crash-safe in place: survives SIGKILL);
- :func:`read_bag`: fast, tolerant reader to numpy arrays (:class:`Recording`);
- :func:`repair_bag`: rebuild index, summary and metadata.yaml of a damaged bag.
"""
from .msgdefs import MessageDefinition, message_definition, normalize_type
from .reader import Recording, TopicData, read_bag, resolve_topic
from .repair import RepairReport, reindex, repair_bag
from .writer import DEFAULT_CHUNK_SIZE, BagWriter

__all__ = ['BagWriter', 'DEFAULT_CHUNK_SIZE', 'MessageDefinition', 'Recording',
           'RepairReport', 'TopicData', 'message_definition', 'normalize_type', 'read_bag',
           'reindex', 'repair_bag', 'resolve_topic']
