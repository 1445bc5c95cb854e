"""Configuration: `load_config(path) -> AppConfig`, typed and immutable; see docs/configuration.md."""

from daemon.core.config.loader import dump_config, load_config, parse_config
from daemon.core.config.schema import (
                                  AppConfig,
                                  Assist,
                                  Attractor,
                                  Can,
                                  Coverage,
                                  Freshness,
                                  Fusion,
                                  Grid,
                                  Hypotheses,
                                  Length,
                                  Logging,
                                  Mounting,
                                  Obd,
                                  Planner,
                                  Recording,
                                  Sensor,
                                  Service,
                                  SpeedAdvice,
                                  Vehicle,
                                  Weights,
                                  Zenoh,
)

__all__ = [
    "AppConfig", "Assist", "Attractor", "Can", "Coverage", "Freshness", "Fusion", "Grid", "Hypotheses", "Length",
    "Logging", "Mounting", "Obd", "Planner", "Recording", "Sensor", "Service", "SpeedAdvice", "Vehicle", "Weights",
    "Zenoh",
    "dump_config", "load_config", "parse_config",
]
