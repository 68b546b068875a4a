"""The built-in planners; select them by name through ``planner.base.make_planner``."""
