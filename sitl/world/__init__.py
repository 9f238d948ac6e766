"""The simulated world: DodgeDrone-style scenes, their motion, files and collision queries.

See README.md in this folder for the frame, the scene kinds and densities, the motion model
of dynamic obstacles and the scene file format.
"""
from sitl.world.generate import (
    GOAL_BOX,
    KINDS,
    SPLITS,
    START_BOX,
    TEST_SEEDS,
    TRAIN_SEEDS,
    VAL_SEEDS,
    generate_scene,
    scene_from_spec,
    seeds_for_split,
    split_of_seed,
)
from sitl.world.scene import (
    ConstantVelocitySpheres,
    CourseBox,
    Cylinders,
    ObstacleSnapshot,
    RandomAccelerationSpheres,
    Scene,
    StaticSpheres,
)
from sitl.world.scene_file import (
    SCHEMA_VERSION,
    SceneFileError,
    load_scene,
    save_scene,
    scene_from_json,
    scene_to_json,
)

__all__ = [
    "Scene", "CourseBox", "StaticSpheres", "ConstantVelocitySpheres", "RandomAccelerationSpheres",
    "Cylinders", "ObstacleSnapshot", "generate_scene", "scene_from_spec", "KINDS", "SPLITS",
    "TRAIN_SEEDS", "VAL_SEEDS", "TEST_SEEDS", "START_BOX", "GOAL_BOX", "seeds_for_split",
    "split_of_seed", "SCHEMA_VERSION", "SceneFileError", "load_scene", "save_scene",
    "scene_to_json", "scene_from_json",
]
