"""The config: parse (read a TOML file and check every key) and write (Config -> TOML)."""

from stickslip.config.parse import Config, example_config_path, load_config, parse_config
from stickslip.config.write import write_config

__all__ = ["Config", "example_config_path", "load_config", "parse_config", "write_config"]
