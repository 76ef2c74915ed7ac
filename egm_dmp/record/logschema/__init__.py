"""Generated protobuf code for the egm-dmp session log schema (``proto/egm_dmp_log.proto``).

Regenerate with ``python -m grpc_tools.protoc --proto_path=proto
--python_out=egm_dmp/record/logschema --pyi_out=egm_dmp/record/logschema egm_dmp_log.proto``.
"""
