"""The wire: every message model (`fleet.wire.messages`) and every key expression with its
QoS (`fleet.wire.keys`)."""
