"""The asyncio shell around the pure core: in-memory and Zenoh runners, launcher, benchmarks."""
