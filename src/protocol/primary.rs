//! Primary/secondary interface codec (TCP 30001/30002): robot state sub-packages, version message, runtime exceptions.
