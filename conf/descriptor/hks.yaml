name: hks
params: {}
