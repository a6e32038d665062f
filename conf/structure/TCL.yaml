name: TCL
structures: [TCL]
