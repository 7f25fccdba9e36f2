algo: central_qv
