"""The safety core: the force-limited executor, the confirm triggers, the outcome record."""
