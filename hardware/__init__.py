"""Device interfaces (Arm, Camera, TactileSensor), their backends and the rig factory."""
