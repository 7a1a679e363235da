"""Validated configuration records shared by the controller, the console and the CLI.

Every record is a frozen pydantic model that refuses unknown fields, NaN and infinity. Files
(YAML or JSON) are read with :func:`load_model`, whose errors name the file and the field.
Units are SI throughout: m, s, N, N/m, N·s/m, kg. The records live by subject: the base and
loading (`base`), the control stack (`control`), the strategies (`strategies`), the virtual
subjects (`subjects`) and the protocols (`protocols`); every name is imported from here.
"""

from .base import (
    ConfigError,
    Finite,
    NonNegative,
    Positive,
    Strict,
    Vec3,
    format_validation_error,
    load_model,
    parse_text,
    read_text_file,
    resolve_shipped,
    shipped_files,
    validate_model,
)
from .control import (
    DEFAULT_VIRTUAL_MASS,
    AdmittanceConfig,
    ClikConfig,
    InterpretationConfig,
    LoopConfig,
)
from .protocols import LinePath, PointsPath, ProtocolConfig, Workspace
from .strategies import (
    FHA_PARAMS,
    FLA_PARAMS,
    MPVA_PRESET_FIELDS,
    STRATEGY_NAMES,
    FixedGainsParams,
    FuzzyParams,
    MPVAParams,
    MPVAPreset,
    StiffnessBounds,
    StrategyConfig,
    strategy_config,
    strategy_with,
)
from .subjects import ResistHand, SubjectParams, SubjectSet, TwinProvenance

__all__ = [
    "DEFAULT_VIRTUAL_MASS",
    "FHA_PARAMS",
    "FLA_PARAMS",
    "MPVA_PRESET_FIELDS",
    "STRATEGY_NAMES",
    "AdmittanceConfig",
    "ClikConfig",
    "ConfigError",
    "Finite",
    "FixedGainsParams",
    "FuzzyParams",
    "InterpretationConfig",
    "LinePath",
    "LoopConfig",
    "MPVAParams",
    "MPVAPreset",
    "NonNegative",
    "PointsPath",
    "Positive",
    "ProtocolConfig",
    "ResistHand",
    "StiffnessBounds",
    "Strict",
    "StrategyConfig",
    "SubjectParams",
    "SubjectSet",
    "TwinProvenance",
    "Vec3",
    "Workspace",
    "format_validation_error",
    "load_model",
    "parse_text",
    "read_text_file",
    "resolve_shipped",
    "shipped_files",
    "strategy_config",
    "strategy_with",
    "validate_model",
]
