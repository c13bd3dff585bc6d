"""Session logs: one MCAP file per process, Foxglove schemas, at most 100 ms lost to a SIGKILL.

The master and the slave each write one log, on one time base: a message's
MCAP ``log_time`` is the process clock (``CLOCK_MONOTONIC`` in ns) when it was
logged; its ``publish_time`` and its ``timestamp`` field are the sample's own
time ``t_ns``.  Every message is JSON; a channel's schema is a JSON Schema.
Foxglove's well-known schemas are used where one exists, so the file opens in
Foxglove with working 3D, plot and log panels:

====================  =======================  =============================
kind (writer method)  topic (``p`` = process)  schema
====================  =======================  =============================
``command``           ``/p/command``           ``telesurg.Command``
``wrench``            ``/p/wrench``            ``telesurg.Wrench``
``prediction``        ``/p/prediction``        ``telesurg.Prediction``
``rendered_force``    ``/p/rendered_force``    ``telesurg.RenderedForce``
``safety``            ``/p/safety``            ``telesurg.SafetyTransition``
``link``              ``/p/link/metrics``      ``telesurg.LinkMetrics``
``loop``              ``/p/loop/stats``        ``telesurg.LoopStats``
``tip_pose``          ``/p/tip_pose``          ``foxglove.PoseInFrame``
``joints``            ``/p/joint_states``      ``foxglove.JointStates``
``frame_transforms``  ``/tf``                  ``foxglove.FrameTransforms``
``log``               ``/p/log``               ``foxglove.Log``
====================  =======================  =============================

Every topic but ``/tf`` carries the process name, so the two logs of one
session can be opened together in Foxglove (it merges files) without their
link or loop statistics landing on one topic.  :meth:`SessionLog.publish`
adds a topic of the caller's (the slave's ``/robot_description``).  Lengths
are millimetres in the telesurg schemas and metres in Foxglove's (converted
on write and on read).

Durability
----------
Messages are gathered into MCAP chunks (LZ4).  At the first write at least
``flush_interval_s`` of log time after the last flush, the chunk is closed
and written to the operating system, so a process killed with SIGKILL loses
at most the messages of the last ``flush_interval_s`` (provided it keeps
logging, as the 1 kHz loop does; an idle caller can call
:meth:`SessionLog.maybe_flush`).  ``fsync`` (which survives power loss, and
takes 1-10 ms here) runs after each flush in a helper thread, so the loop
never waits for the disk.  A file that was never closed has no summary or
footer; :func:`read_session` reads it linearly and returns every message up
to the last complete chunk.

JSON cannot hold NaN or infinities: a non-finite number is written as
``null`` and read back as NaN.
"""

from telesurg.teleop._log_reader import SessionRecord, TopicLog, read_session
from telesurg.teleop._log_schema import FrameTransform, session_topics
from telesurg.teleop._log_summary import compare_sessions, export_demonstration_csv, summarize
from telesurg.teleop._log_writer import SessionLog

__all__ = [
    "FrameTransform",
    "SessionLog",
    "SessionRecord",
    "TopicLog",
    "compare_sessions",
    "export_demonstration_csv",
    "read_session",
    "session_topics",
    "summarize",
]
