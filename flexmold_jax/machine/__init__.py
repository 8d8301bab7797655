"""The flexible-mold machine (paper Sec. 3-5.3): scene, contact, deflation, p*, interior sub-problem."""
from .contact import project_to_pipes, segment_distances
from .deflate import DeflationError, DeflationResult, Sensor, deflate, height_at
from .scene import (ContactConfig, MachineScene, MaterialConfig, MembraneConfig, Schedule, Support, default_scene,
                    load_scene, square_supports)
