"""The user's own workloads: imported from files or captured by the proxy, stored in rlqopt's PostgreSQL tables."""
