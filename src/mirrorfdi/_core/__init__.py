"""Shared vocabulary: shape aliases, errors and numerical settings."""
