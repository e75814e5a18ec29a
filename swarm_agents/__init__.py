"""Robot-side code: the pure algorithm core (core/), the asyncio shell (runtime/) and the CLI."""
