//! Sensor ingestion tasks: skeleton and depth listeners, per-camera validation, latest-wins delivery to the controller.
