"""The engine protocol: JSON lines between the extension (or any client) and the engine process.

The protocol (commands, fields, events, compatibility) is documented in docs/engine-protocol.md;
why a separate process, in docs/design.md, "One engine process". ``core/engine/client.py`` is the
client half (no torch), ``core/engine/server.py`` the loop inside the child, and
``core/engine/request.py`` reads and checks each request line. A change to the protocol changes
that document and, when an older client could notice it, ``PROTOCOL_VERSION``.
"""

PROTOCOL_VERSION = 2

# The environment variable that gives the engine process its CPU threads (the client sets it from
# the preferences; unset = 1, docs/engine-protocol.md).
THREADS_ENV = "SG_ENGINE_THREADS"
