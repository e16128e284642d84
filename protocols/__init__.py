"""What the processes must agree on: message types, MAVLink helpers, zenoh keys,
codecs, frame conversions and the typed-parameter schema.

This package imports nothing else of the project.
"""
