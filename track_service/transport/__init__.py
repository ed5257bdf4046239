"""The track service over Zenoh: the wire protocol, the service and its client, key names,
session configuration, the busy-waiting inbox, and the exchange's bench."""
