<View>
  <Header value="$dataset · $item_id"/>
  <Text name="instruction" value="$instruction"/>
  <Video name="video" value="$video" frameRate="$fps" sync="audio"/>
  <Audio name="audio" value="$video" sync="video"/>
  <Image name="picture" value="$picture" zoom="true"/>
  <Header value="Is the sound synchronized with what you see, within 100 ms?"/>
  <Choices name="synchronized" toName="video" choice="single-radio" required="true" showInline="true">
    <Choice value="yes"/>
    <Choice value="no"/>
    <Choice value="unsure"/>
  </Choices>
  <Header value="Is the sound relevant to the manipulation?"/>
  <Choices name="relevant" toName="video" choice="single-radio" required="true" showInline="true">
    <Choice value="yes"/>
    <Choice value="no"/>
    <Choice value="unsure"/>
  </Choices>
  <TextArea name="notes" toName="video" rows="2" placeholder="Notes (optional)"/>
</View>
