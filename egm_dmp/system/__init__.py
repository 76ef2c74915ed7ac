"""Operating-system helpers shared by the loop, the writer process, the echo server and the
simulator: CPU affinity and real-time scheduling, UDP sockets, and the command-line parser
and broken-pipe handling of ``egm-dmp`` and ``egm-sim``. Standard library only.
"""
