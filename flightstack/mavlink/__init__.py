"""The vehicle's MAVLink side towards ground stations and APIs (see ``link``)."""

from .link import GcsLinks

__all__ = ["GcsLinks"]
