"""The flight application: smoother, controller, safety supervisor, telemetry, service and CLI."""
