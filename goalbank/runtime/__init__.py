"""The deployment runtime: bank goals served to a running agent, and missions chained by a planner.

`GoalAgent` (agent.py) binds a policy to a bank; `run_missions` (missions.py) runs a planner's
sub-tasks with their goals; `planners/` holds the planners; `audit.py` the audit trail.
"""

from goalbank.runtime.agent import GoalAgent, ServedGoal
from goalbank.runtime.audit import AuditLog, EpisodeRecord
from goalbank.runtime.missions import MissionOutcome, SubTaskOutcome, run_missions
from goalbank.runtime.planners import LLMPlanner, Plan, RulePlanner, SubTask, TaskCatalog, get_planner

__all__ = ["AuditLog", "EpisodeRecord", "GoalAgent", "LLMPlanner", "MissionOutcome", "Plan", "RulePlanner",
           "ServedGoal", "SubTask", "SubTaskOutcome", "TaskCatalog", "get_planner", "run_missions"]
