"""The benches: in-process speed, the node graph, the CAN link, recording, the
fault-injection bench (chaos), the starvation replay, the DOB transients,
identification, and the results pages written from their JSON (report)."""
