"""SITL-style harness: footage and procedural cameras, a mock ArduCopter that speaks real MAVLink, closed-loop scenarios."""
