"""The campaign store, under its earlier path: see :mod:`iictrl.store`.

The store serves every campaign, not only the paper's studies, and lives
at the top of the package since campaigns of any loop exist; this module
gives the same objects under the earlier name.
"""

from ..store import (  # noqa: F401
    CASE_COLUMNS, MAX_JSON_DEPTH, STORE_VERSION, CampaignStore, RowRules,
    StoreError, StoreLockedError, load_json)

__all__ = ["CampaignStore", "StoreError", "StoreLockedError", "RowRules",
           "CASE_COLUMNS", "STORE_VERSION", "MAX_JSON_DEPTH"]
