algo: iac_v
