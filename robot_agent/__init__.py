"""The per-robot agent: pose estimation from the motor controller's telemetry (EKF)."""
