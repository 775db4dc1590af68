"""Versioned experiment parameters: pydantic sections and one YAML file per profile."""

from params.profile import (
    PROJECT_ROOT,
    Profile,
    ProfileError,
    load_profile,
    profile_file,
    profile_path,
    resolve_path,
)

__all__ = [
    "PROJECT_ROOT",
    "Profile",
    "ProfileError",
    "load_profile",
    "profile_file",
    "profile_path",
    "resolve_path",
]
