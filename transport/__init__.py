"""Message transport: interface, key expressions, codec, in-memory bus, fault wrapper, Zenoh adapter."""
