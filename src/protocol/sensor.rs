//! Sensor protocol v1 codec: NDJSON skeleton messages and length-prefixed depth frames (product spec §4).
