name: TB
structures: [TB]
