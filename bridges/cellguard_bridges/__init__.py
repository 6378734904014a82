"""cellguard bridges: senders from real trackers and depth cameras to cellguard's sensor
protocol v1 (docs/cameras.md). The core (`protocol`, `clock`, `client`) and every mapping are
pure Python; vendor SDKs are imported only inside each bridge's `main`, at run time."""

__version__ = "0.1.0"
