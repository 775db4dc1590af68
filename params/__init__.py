"""Versioned experiment parameters: pydantic sections and one YAML file per profile."""

from params.profile import Profile, ProfileError, load_profile, profile_path, resolve_path

__all__ = ["Profile", "ProfileError", "load_profile", "profile_path", "resolve_path"]
