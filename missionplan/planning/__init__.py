"""Planning: targets and fleet in, a deployment (a pose per vehicle) out.

Stages (targets, clustering, matching, assignment, deployment, objective) import only the shared
types; :mod:`.pipeline` chains them and decides planning policy.
"""
