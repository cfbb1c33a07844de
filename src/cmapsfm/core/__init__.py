"""The ground floor every wing stands on: the workspace layout, typed options, the executor,
errors and exit codes, atomic writes, resume state, progress, cost metering and the one
pycolmap import. It imports no other wing."""
