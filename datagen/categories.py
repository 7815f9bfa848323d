"""The ten object categories of the paper and how PartNet-Mobility names them."""

CATEGORIES = (
    "dishwasher",
    "trashcan",
    "safe",
    "oven",
    "storage",
    "table",
    "microwave",
    "refrigerator",
    "washing_machine",
    "box",
)

PARTNET_TO_CATEGORY = {
    "Dishwasher": "dishwasher",
    "TrashCan": "trashcan",
    "Safe": "safe",
    "Oven": "oven",
    "StorageFurniture": "storage",
    "Table": "table",
    "Microwave": "microwave",
    "Refrigerator": "refrigerator",
    "WashingMachine": "washing_machine",
    "Box": "box",
}

CATEGORY_TO_PARTNET = {v: k for k, v in PARTNET_TO_CATEGORY.items()}

# The joint types a frame's parts have (docs/FORMAT.md), in the order readers number them.
FRAME_JOINT_TYPES = ("fixed", "revolute", "prismatic")

# Articulated-part counts of the paper's dataset table (min, max).
PART_COUNT_RANGE = {
    "dishwasher": (1, 2),
    "trashcan": (1, 2),
    "safe": (1, 1),
    "oven": (1, 3),
    "storage": (1, 14),
    "table": (1, 9),
    "microwave": (1, 2),
    "refrigerator": (1, 3),
    "washing_machine": (1, 1),
    "box": (1, 4),
}

# Joint types the paper's table lists per category.
JOINT_TYPES = {
    "dishwasher": ("revolute", "prismatic"),
    "trashcan": ("revolute", "prismatic"),
    "safe": ("revolute",),
    "oven": ("revolute",),
    "storage": ("revolute", "prismatic"),
    "table": ("revolute", "prismatic"),
    "microwave": ("revolute", "prismatic"),
    "refrigerator": ("revolute",),
    "washing_machine": ("revolute",),
    "box": ("revolute",),
}

# CAD models per category used by the paper (trainval, test): its appendix table.
PAPER_MODELS = {
    "dishwasher": (33, 9),
    "trashcan": (47, 11),
    "safe": (24, 6),
    "oven": (14, 4),
    "storage": (266, 68),
    "table": (60, 16),
    "microwave": (10, 3),
    "refrigerator": (33, 9),
    "washing_machine": (13, 4),
    "box": (20, 6),
}
