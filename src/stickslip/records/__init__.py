"""Measured records in: reading, units, checks, glitches, and records made from arrays."""

from stickslip.records.read import load_record, parse_mapping, record_from_arrays

__all__ = ["load_record", "parse_mapping", "record_from_arrays"]
