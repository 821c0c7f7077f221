"""What the API and the workers agree on, defined once: job types and statuses, each job type's
payload, the train plan and its parameters, and the queue that carries job ids between them.

Torch-free and database-free (pydantic, and Huey only when a queue is opened), so the server
imports it without importing ``workers`` or ``models``.
"""
