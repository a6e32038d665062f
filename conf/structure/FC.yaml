name: FC
structures: [FC]
