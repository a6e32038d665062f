name: wks
params: {}
