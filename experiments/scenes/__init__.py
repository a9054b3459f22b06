"""PyBullet hand scenes: execute joint trajectories on dynamic objects, record contacts and
object motion, analyse the grasp and render images (issue 6).

:class:`Scene` runs any joint or actuator trajectory; :func:`run_grasp_scene` plans and runs
a hold / rotate / translate of a primitive object; :func:`run_adapted_scene` executes the
pipeline's adapted trajectories; the paper's tasks are :func:`pouring_task`,
:func:`jar_task`, :func:`latch_task`, :func:`priority_task` and :func:`carrom_task`.
"""

from .adapted import run_adapted_scene
from .analysis import (GraspEvaluation, compare_grasps, detect_drop, evaluate_grasp,
                       evaluate_step, grasp_type, merge_contacts, slip, summarize)
from .poses import interpolate_poses
from .records import CONTACT_COLUMNS, BodyRecord, SceneResult, StepContacts
from .runner import Scene, StepState, interpolate_trajectory
from .task_carrom import carrom_task
from .task_jar import LidStop, jar_task
from .task_latch import latch_task
from .task_pour import axis_deviation, pour_base_poses
from .task_priority import PoseFeedback, TripodGrip, priority_task, tripod_grip
from .tasks import (ExecutableGrasp, SceneTrajectory, TaskOutcome, grasp_trajectory,
                    judge_criteria, make_object, object_motion_trajectory,
                    plan_executable_grasp, pouring_task, run_grasp_scene)

__all__ = ["Scene", "SceneResult", "StepContacts", "StepState", "BodyRecord", "CONTACT_COLUMNS",
           "interpolate_trajectory", "interpolate_poses",
           "GraspEvaluation", "compare_grasps", "detect_drop", "evaluate_grasp",
           "evaluate_step", "grasp_type", "merge_contacts", "slip", "summarize",
           "ExecutableGrasp", "SceneTrajectory", "grasp_trajectory", "make_object",
           "object_motion_trajectory", "plan_executable_grasp", "run_grasp_scene",
           "run_adapted_scene", "TaskOutcome", "judge_criteria", "pouring_task", "jar_task", "latch_task",
           "priority_task", "carrom_task", "LidStop", "PoseFeedback", "TripodGrip", "tripod_grip", "axis_deviation", "pour_base_poses"]
