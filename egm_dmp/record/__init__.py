"""Session recording: the shared-memory ring, the recorder the loop calls, the MCAP
writer process and the reader.
"""
