algo: iac_q
