"""Conversion between the official LCPS state dict (github.com/zhangzw12319/lcps) and this model."""

from lcps_model.convert.official_keys import (
    OFFSET_ORIGIN_SHIFT,
    KeyRule,
    class_row_permutation,
    official_key_rules,
)
from lcps_model.convert.state_dict import ConversionReport, convert_official_state_dict, strip_ddp_prefix

__all__ = ["ConversionReport", "KeyRule", "convert_official_state_dict", "strip_ddp_prefix", "OFFSET_ORIGIN_SHIFT", "class_row_permutation", "official_key_rules"]
