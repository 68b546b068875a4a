"""uavscan planner package."""
