algo: central_v
