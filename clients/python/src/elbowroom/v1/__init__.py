"""Messages and stubs generated from elbowroom.proto at build time (nothing here is committed)."""
