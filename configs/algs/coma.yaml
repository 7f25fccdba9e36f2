algo: coma
