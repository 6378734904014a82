//! Robot link task: RTDE client, URScript and dashboard commands, reconnect with backoff.
