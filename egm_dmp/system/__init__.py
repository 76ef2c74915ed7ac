"""Operating-system helpers shared by the loop, the writer process, the echo server and the
simulator: CPU affinity and real-time scheduling. Standard library only.
"""
