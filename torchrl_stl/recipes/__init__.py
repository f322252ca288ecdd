"""Recipes: short functions wiring the library's factories, shared by the CLI and the tests."""
