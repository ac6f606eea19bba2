"""REST backend (FastAPI): runs as jobs, session store, uploads, auth, executors."""
