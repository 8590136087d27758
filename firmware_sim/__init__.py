"""The emulated side of the bridge: CANopen drive nodes (``drive``) around a plant (``physics``)."""
