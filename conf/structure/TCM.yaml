name: TCM
structures: [TCM]
