"""The DSN and what runs it: the architecture (:mod:`.dsn`, :mod:`.encoders`, :mod:`.normals`),
checkpoints (:mod:`.checkpoint`) and their range calibration (:mod:`.calibration`), the CPU
inference engines (:mod:`.engine`), export to ONNX / TorchScript (:mod:`.export`) and parameter
counts (:mod:`.info`)."""
