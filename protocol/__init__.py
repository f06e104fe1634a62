"""What crosses the wire: key expressions, messages and codec, zenoh sessions, fault models."""
