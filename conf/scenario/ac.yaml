# @package _global_
# AC: the adaptive law without the quantizer (v = K x), eta ≡ 1.
scenario:
  name: ac
  controllers: [ac]
