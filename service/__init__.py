"""uavscan service package."""
