"""Manipulator dynamics (pure numpy + a MultibodyPlant-backed model) and passive decomposition."""

from .base import (
    ManipulatorModel,
    coriolis_from_partials,
    gravity_vector,
    mass_matrix_rate_from_partials,
)
from .decomposition import (
    PassiveDecomposition,
    decode_controls,
    passive_decomposition,
    transform_forces,
)
from .multibody import (
    MODELS_DIR,
    PLANAR7_PARAMETERS,
    MultibodyManipulator,
    arm7_urdf,
    planar_chain_urdf,
    write_model_files,
)
from .planar_chain import ClosedFormPlanarChain, validate_chain_parameters

__all__ = [
    "MODELS_DIR",
    "PLANAR7_PARAMETERS",
    "ClosedFormPlanarChain",
    "ManipulatorModel",
    "MultibodyManipulator",
    "PassiveDecomposition",
    "arm7_urdf",
    "coriolis_from_partials",
    "decode_controls",
    "gravity_vector",
    "mass_matrix_rate_from_partials",
    "passive_decomposition",
    "planar_chain_urdf",
    "transform_forces",
    "validate_chain_parameters",
    "write_model_files",
]
