"""A finished sparse model and what is measured on it: the models on disk, the report counted
from the database and the models, the model's own frame (which way is up, the plan), and its
errors against ground truth."""
