"""Device drivers: sans-IO protocol codecs plus thin asyncio transports and emulators."""
