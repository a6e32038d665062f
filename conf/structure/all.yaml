name: all
structures: [FB, TB, FC, TCM, TCL]
