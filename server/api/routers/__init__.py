"""One router per concern: operations, optimizer, models, cleaning jobs."""
